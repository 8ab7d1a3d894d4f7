//! The operations every backend provides, with their shape rules (shared by the CPU and
//! GPU implementations so that both accept and refuse exactly the same inputs).

use crate::error::{Error, Result};
use crate::tensor::Tensor;

/// A pointwise activation, fused into a matmul or applied alone.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Activation {
    /// The identity.
    #[default]
    None,
    /// `max(x, 0)`.
    Relu,
    /// `x * Phi(x)` with the normal CDF through erf (PyTorch's default `nn.GELU()`;
    /// erf to 1.5e-7, see [`crate::math::erf`]).
    Gelu,
    /// `x * sigmoid(x)`.
    Silu,
}

impl Activation {
    /// The code the shaders use.
    pub(crate) fn code(self) -> u32 {
        match self {
            Activation::None => 0,
            Activation::Relu => 1,
            Activation::Gelu => 2,
            Activation::Silu => 3,
        }
    }

    /// Applies the activation to every value of `xs` in place: one match, then a loop
    /// the compiler can vectorise (8 lanes wide where the CPU has AVX2:
    /// `crate::math::avx2`).
    pub fn apply_all(self, xs: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        if crate::math::avx2() {
            // SAFETY: the CPU has AVX2.
            return unsafe { self.apply_all_avx2(xs) };
        }
        self.apply_all_body(xs)
    }

    /// [`Activation::apply_all`] compiled for AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn apply_all_avx2(self, xs: &mut [f32]) {
        self.apply_all_body(xs)
    }

    #[inline(always)]
    fn apply_all_body(self, xs: &mut [f32]) {
        #[inline(always)]
        fn each(xs: &mut [f32], f: impl Fn(f32) -> f32) {
            xs.iter_mut().for_each(|x| *x = f(*x));
        }
        match self {
            Activation::None => {}
            Activation::Relu => each(xs, |x| Activation::Relu.apply(x)),
            Activation::Gelu => each(xs, |x| Activation::Gelu.apply(x)),
            Activation::Silu => each(xs, |x| Activation::Silu.apply(x)),
        }
    }

    /// Applies the activation to one value (the CPU backend's definition).
    #[inline(always)]
    pub fn apply(self, x: f32) -> f32 {
        match self {
            Activation::None => x,
            Activation::Relu => x.max(0.0),
            Activation::Gelu => {
                0.5 * x * (1.0 + crate::math::erf(x * std::f32::consts::FRAC_1_SQRT_2))
            }
            Activation::Silu => x / (1.0 + crate::math::exp(-x)),
        }
    }
}

/// A batched matrix product `out = act(op(A) op(B) + bias)`.
///
/// `A` is `[..batch, m, k]` (`[..batch, k, m]` with `trans_a`); `B` is `[..batch, k, n]`
/// (`[..batch, n, k]` with `trans_b`) or 2-D and shared by the whole batch (a weight);
/// `bias` has `n` values. The output is `[..batch, m, n]`. A linear layer with PyTorch's
/// `[out, in]` weight is `trans_b` with a 2-D `B`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Matmul {
    /// Read A transposed.
    pub trans_a: bool,
    /// Read B transposed.
    pub trans_b: bool,
    /// Applied after the bias.
    pub activation: Activation,
}

/// The sizes of a checked matmul.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct MatmulDims {
    pub batch: usize,
    pub m: usize,
    pub n: usize,
    pub k: usize,
    /// Whether B has one matrix per batch element (else it is shared).
    pub b_batched: bool,
    pub out_shape: Vec<usize>,
}

impl Matmul {
    pub(crate) fn dims(&self, a: &Tensor, b: &Tensor, bias: Option<&Tensor>) -> Result<MatmulDims> {
        const OP: &str = "matmul";
        let (sa, sb) = (a.shape(), b.shape());
        if sa.len() < 2 || sb.len() < 2 {
            return Err(Error::shape(
                OP,
                format!("A {sa:?} and B {sb:?} must have at least 2 dimensions"),
            ));
        }
        let (lead, mat) = sa.split_at(sa.len() - 2);
        let (m, k) = if self.trans_a {
            (mat[1], mat[0])
        } else {
            (mat[0], mat[1])
        };
        let (b_lead, b_mat) = sb.split_at(sb.len() - 2);
        let (kb, n) = if self.trans_b {
            (b_mat[1], b_mat[0])
        } else {
            (b_mat[0], b_mat[1])
        };
        if k != kb {
            return Err(Error::shape(
                OP,
                format!("inner sizes differ: A {sa:?} gives k = {k}, B {sb:?} gives {kb}"),
            ));
        }
        let b_batched = !b_lead.is_empty();
        if b_batched && b_lead != lead {
            return Err(Error::shape(
                OP,
                format!("batch dimensions differ: A {sa:?}, B {sb:?}"),
            ));
        }
        if let Some(bias) = bias
            && bias.len() != n
        {
            return Err(Error::shape(
                OP,
                format!("bias has {} values for {n} output columns", bias.len()),
            ));
        }
        let mut out_shape = lead.to_vec();
        out_shape.extend([m, n]);
        Ok(MatmulDims {
            batch: lead.iter().product(),
            m,
            n,
            k,
            b_batched,
            out_shape,
        })
    }
}

/// Multi-head attention `softmax(q k^T * scale) v` per head, keys optionally masked.
///
/// `q` is `[B, nq, heads * dq]`, `k` is `[B, nk, heads * dq]`, `v` is `[B, nk, heads * dv]`
/// (queries and keys/values may come from different sources: cross-attention), the mask
/// `[B, nk]` holds 1 for keys to attend to and 0 for padding. The output is
/// `[B, nq, heads * dv]`. A query whose keys are all masked gets zeros.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Attention {
    /// Number of heads.
    pub heads: usize,
    /// Score scale; `None` is `1 / sqrt(dq)`.
    pub scale: Option<f32>,
}

/// The sizes of a checked attention.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct AttentionDims {
    pub batch: usize,
    pub nq: usize,
    pub nk: usize,
    pub dq: usize,
    pub dv: usize,
}

impl Attention {
    pub(crate) fn dims(
        &self,
        q: &Tensor,
        k: &Tensor,
        v: &Tensor,
        mask: Option<&Tensor>,
    ) -> Result<AttentionDims> {
        const OP: &str = "attention";
        let (sq, sk, sv) = (q.shape(), k.shape(), v.shape());
        if sq.len() != 3 || sk.len() != 3 || sv.len() != 3 {
            return Err(Error::shape(
                OP,
                format!("q {sq:?}, k {sk:?} and v {sv:?} must be [batch, tokens, width]"),
            ));
        }
        let h = self.heads;
        if h == 0 || sq[2] % h != 0 || sv[2] % h != 0 {
            return Err(Error::shape(
                OP,
                format!(
                    "widths {} and {} must be multiples of {h} heads",
                    sq[2], sv[2]
                ),
            ));
        }
        if sk[0] != sq[0] || sv[0] != sq[0] || sk[1] != sv[1] || sk[2] != sq[2] {
            return Err(Error::shape(
                OP,
                format!("q {sq:?}, k {sk:?} and v {sv:?} do not fit together"),
            ));
        }
        if let Some(m) = mask
            && m.shape() != [sq[0], sk[1]]
        {
            return Err(Error::shape(
                OP,
                format!(
                    "the key mask is {:?}, expected [{}, {}]",
                    m.shape(),
                    sq[0],
                    sk[1]
                ),
            ));
        }
        Ok(AttentionDims {
            batch: sq[0],
            nq: sq[1],
            nk: sk[1],
            dq: sq[2] / h,
            dv: sv[2] / h,
        })
    }

    pub(crate) fn scale_for(&self, dq: usize) -> f32 {
        self.scale.unwrap_or(1.0 / (dq.max(1) as f32).sqrt())
    }
}

/// Checks a rotary embedding's tables: `x` is `[B, n, heads * dh]` and `cos`, `sin` are
/// `[n - first, dh]` with `dh` even. Returns `(n, dh)`.
pub(crate) fn check_rope(
    x: &Tensor,
    cos: &Tensor,
    sin: &Tensor,
    heads: usize,
    first: usize,
) -> Result<(usize, usize)> {
    const OP: &str = "rope";
    let s = x.shape();
    if s.len() != 3
        || heads == 0
        || !s[2].is_multiple_of(heads)
        || !(s[2] / heads).is_multiple_of(2)
        || first > s[1]
    {
        return Err(Error::shape(
            OP,
            format!(
                "x {s:?} must be [batch, tokens, heads * even head size] with at least {first} tokens"
            ),
        ));
    }
    let (n, dh) = (s[1], s[2] / heads);
    let want = [n - first, dh];
    if cos.shape() != want || sin.shape() != want {
        return Err(Error::shape(
            OP,
            format!(
                "cos {:?} and sin {:?} must be {want:?}",
                cos.shape(),
                sin.shape()
            ),
        ));
    }
    Ok((n, dh))
}

/// The largest `k` of [`Backend::knn`].
pub const MAX_K: usize = 32;

/// How [`Backend::segment_reduce`] combines a segment's rows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Segment {
    /// Channel-wise maximum.
    Max,
    /// Channel-wise mean.
    Mean,
}

/// Checks `[B, N, 3]` point batches; returns `(B, N)`.
pub(crate) fn check_points(op: &'static str, what: &str, t: &Tensor) -> Result<(usize, usize)> {
    match t.shape() {
        [b, n, 3] => Ok((*b, *n)),
        s => Err(Error::shape(
            op,
            format!("{what} must be [batch, points, 3], got {s:?}"),
        )),
    }
}

/// Checks a bilinear lookup; returns `(B, H, W, C, N)`.
pub(crate) fn check_bilinear(
    grid: &Tensor,
    points: &Tensor,
) -> Result<(usize, usize, usize, usize, usize)> {
    const OP: &str = "bilinear";
    match (grid.shape(), points.shape()) {
        ([b, h, w, c], [pb, n, 2]) if b == pb && *h > 0 && *w > 0 => Ok((*b, *h, *w, *c, *n)),
        (g, p) => Err(Error::shape(
            OP,
            format!("grid {g:?} must be [B, H, W, C] (H, W > 0) and points {p:?} [B, N, 2]"),
        )),
    }
}

/// Checks a patchify; returns `(B, C, H, W)`.
pub(crate) fn check_patchify(
    images: &Tensor,
    patch: usize,
) -> Result<(usize, usize, usize, usize)> {
    match images.shape() {
        [b, c, h, w] if patch > 0 && h % patch == 0 && w % patch == 0 => Ok((*b, *c, *h, *w)),
        s => Err(Error::shape(
            "patchify",
            format!(
                "images {s:?} must be [B, C, H, W] with H and W multiples of the patch size {patch}"
            ),
        )),
    }
}

/// Checks a sparse convolution; returns `(cin, cout)`.
pub(crate) fn check_sparse_conv(
    x: &Tensor,
    nb: &crate::sparse::NeighborTable,
    weight: &Tensor,
    bias: Option<&Tensor>,
) -> Result<(usize, usize)> {
    const OP: &str = "sparse_conv";
    let (n, cin) = match x.shape() {
        [n, c] => (*n, *c),
        s => {
            return Err(Error::shape(
                OP,
                format!("features must be [voxels, channels], got {s:?}"),
            ));
        }
    };
    let cout = match weight.shape() {
        [k, ci, co] if *k == nb.k && *ci == cin => *co,
        s => {
            return Err(Error::shape(
                OP,
                format!("weight {s:?} must be [{}, {cin}, out channels]", nb.k),
            ));
        }
    };
    if nb.n != n || nb.table.len() != n * nb.k {
        return Err(Error::shape(
            OP,
            format!(
                "the neighbour table is for {} voxels, the features for {n}",
                nb.n
            ),
        ));
    }
    if let Some(&bad) = nb.table.iter().find(|&&j| j >= n as i32) {
        return Err(Error::shape(
            OP,
            format!("neighbour index {bad} is out of range for {n} voxels"),
        ));
    }
    if let Some(b) = bias
        && b.len() != cout
    {
        return Err(Error::shape(
            OP,
            format!("bias has {} values for {cout} output channels", b.len()),
        ));
    }
    Ok((cin, cout))
}

/// A dense 2D convolution of one image stored as pixel rows: input `[height width,
/// Cin]` (row by row), weights `[k^2, Cin, Cout]` for an odd `k x k` kernel (offsets
/// `(dy, dx)` row by row, as a Conv2d weight `[Cout, Cin, ky, kx]` transposed), stride 1,
/// zero padding `dilation (k - 1) / 2` so the output keeps the size, the activation
/// applied after the bias.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2d {
    /// Image rows.
    pub height: usize,
    /// Image columns.
    pub width: usize,
    /// Spacing of the kernel's taps, pixels (1: adjacent).
    pub dilation: usize,
    /// Applied to every output value.
    pub activation: Activation,
}

impl Conv2d {
    /// Checks `x`, `weight` and `bias`; returns `(k, cin, cout)`.
    pub(crate) fn dims(
        &self,
        x: &Tensor,
        weight: &Tensor,
        bias: Option<&Tensor>,
    ) -> Result<(usize, usize, usize)> {
        const OP: &str = "conv2d";
        let pixels = self.height * self.width;
        let cin = match x.shape() {
            [n, c] if *n == pixels && pixels > 0 => *c,
            s => {
                return Err(Error::shape(
                    OP,
                    format!(
                        "input {s:?} must be [{pixels}, channels] for a {} x {} image",
                        self.height, self.width
                    ),
                ));
            }
        };
        let (k, cout) = match weight.shape() {
            [kk, ci, co] if *ci == cin => {
                let k = kk.isqrt();
                if k * k != *kk || k % 2 == 0 {
                    return Err(Error::shape(
                        OP,
                        format!("{kk} kernel offsets are not an odd square"),
                    ));
                }
                (k, *co)
            }
            s => {
                return Err(Error::shape(
                    OP,
                    format!("weight {s:?} must be [k^2, {cin}, out channels]"),
                ));
            }
        };
        if self.dilation == 0 {
            return Err(Error::shape(OP, "the dilation must be at least 1"));
        }
        if let Some(b) = bias
            && b.len() != cout
        {
            return Err(Error::shape(
                OP,
                format!("bias has {} values for {cout} output channels", b.len()),
            ));
        }
        Ok((k, cin, cout))
    }
}

/// Checks segment offsets over `rows` rows: non-decreasing, from 0 to `rows`.
pub(crate) fn check_segments(offsets: &[u32], rows: usize) -> Result<()> {
    let ok = offsets.first() == Some(&0)
        && offsets.last().is_some_and(|&l| l as usize == rows)
        && offsets.windows(2).all(|w| w[0] <= w[1]);
    if !ok {
        return Err(Error::shape(
            "segment_reduce",
            format!("offsets must rise from 0 to the {rows} rows"),
        ));
    }
    Ok(())
}

/// Checks the arguments of `knn`; returns `(B, N, Q)`.
pub(crate) fn check_knn(
    points: &Tensor,
    queries: &Tensor,
    k: usize,
) -> Result<(usize, usize, usize)> {
    let (b, n) = check_points("knn", "points", points)?;
    let (bq, q) = check_points("knn", "queries", queries)?;
    if b != bq {
        return Err(Error::shape(
            "knn",
            format!("{b} point clouds but {bq} query sets"),
        ));
    }
    if k == 0 || k > n || k > MAX_K {
        return Err(Error::shape(
            "knn",
            format!("k must be between 1 and min(N = {n}, {MAX_K}), got {k}"),
        ));
    }
    Ok((b, n, q))
}

/// Checks the arguments of farthest point sampling; returns `(B, N)`.
pub(crate) fn check_fps(points: &Tensor, count: usize, start: usize) -> Result<(usize, usize)> {
    let (b, n) = check_points("farthest_point_sampling", "points", points)?;
    if count > n || (count > 0 && start >= n) {
        return Err(Error::shape(
            "farthest_point_sampling",
            format!("cannot pick {count} points from {n} starting at {start}"),
        ));
    }
    Ok((b, n))
}

/// Checks two tensors for an elementwise binary operation.
pub(crate) fn same_shape(op: &'static str, a: &Tensor, b: &Tensor) -> Result<()> {
    if a.shape() != b.shape() {
        return Err(Error::shape(
            op,
            format!("shapes differ: {:?} and {:?}", a.shape(), b.shape()),
        ));
    }
    Ok(())
}

/// Checks layer-norm parameters against `x`'s last dimension.
pub(crate) fn check_norm_params(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
) -> Result<(usize, usize)> {
    let (rows, cols) = x.rows_cols("layer_norm")?;
    if gamma.len() != cols || beta.len() != cols {
        return Err(Error::shape(
            "layer_norm",
            format!(
                "gamma ({}) and beta ({}) must have the last dimension's {cols} values",
                gamma.len(),
                beta.len()
            ),
        ));
    }
    Ok((rows, cols))
}

/// The output shape of concatenating `parts` along the last dimension.
pub(crate) fn concat_shape(parts: &[&Tensor]) -> Result<Vec<usize>> {
    let first = parts
        .first()
        .ok_or_else(|| Error::shape("concat", "no tensors to concatenate"))?;
    let (lead, _) = first
        .shape()
        .split_at(first.shape().len().saturating_sub(1));
    let mut cols = 0;
    for p in parts {
        let s = p.shape();
        if s.is_empty() || &s[..s.len() - 1] != lead {
            return Err(Error::shape(
                "concat",
                format!("leading dimensions differ: {:?} and {s:?}", first.shape()),
            ));
        }
        cols += s[s.len() - 1];
    }
    let mut shape = lead.to_vec();
    shape.push(cols);
    Ok(shape)
}

/// Checks row indices for a gather from `rows` rows.
pub(crate) fn check_rows(indices: &[u32], rows: usize) -> Result<()> {
    if let Some(&bad) = indices.iter().find(|&&i| i as usize >= rows) {
        return Err(Error::shape(
            "gather_rows",
            format!("row index {bad} is out of range for {rows} rows"),
        ));
    }
    Ok(())
}

/// What a GPU backend has asked of its driver since it was opened (running totals: the
/// difference of two readings is what ran between them).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GpuCounts {
    /// Kernel dispatches.
    pub dispatches: u64,
    /// Queue submissions (each dispatch batch, and each readback's).
    pub submissions: u64,
    /// Storage buffers created (not counting those the pool reused).
    pub storage_buffers: u64,
    /// Index-table buffers created (kernel parameters share one uniform buffer).
    pub tables: u64,
    /// Downloads to the host.
    pub readbacks: u64,
}

impl GpuCounts {
    /// The counts from `earlier` to `self`.
    pub fn since(&self, earlier: &GpuCounts) -> GpuCounts {
        GpuCounts {
            dispatches: self.dispatches - earlier.dispatches,
            submissions: self.submissions - earlier.submissions,
            storage_buffers: self.storage_buffers - earlier.storage_buffers,
            tables: self.tables - earlier.tables,
            readbacks: self.readbacks - earlier.readbacks,
        }
    }
}

/// The operations of the network, on one backend. Tensors must live on the backend
/// that is asked to use them.
///
/// Every method is required (none has a default), so that a backend or a wrapper (the
/// FLOP counter of `profile`) cannot miss one silently.
pub trait Backend: Send + Sync {
    /// A short description, e.g. `"CPU (2 threads)"` or the adapter's name.
    fn name(&self) -> String;
    /// Copies host values into a tensor of `shape` on this backend.
    fn upload(&self, data: &[f32], shape: &[usize]) -> Result<Tensor>;
    /// Whether this backend is a software rendition of a GPU (such as Mesa's lavapipe),
    /// whose speed says nothing about GPUs.
    fn is_software(&self) -> bool;
    /// Waits until all submitted work has finished (a no-op on the CPU); benchmarks stop
    /// their clocks after it.
    fn synchronize(&self) -> Result<()>;
    /// What this backend has asked of a GPU driver so far; `None` on the CPU.
    fn gpu_counts(&self) -> Option<GpuCounts>;
    /// Copies a tensor's values back to the host.
    fn download(&self, t: &Tensor) -> Result<Vec<f32>>;
    /// `act(op(A) op(B) + bias)`, see [`Matmul`].
    fn matmul(&self, a: &Tensor, b: &Tensor, bias: Option<&Tensor>, spec: Matmul)
    -> Result<Tensor>;
    /// Layer norm over the last dimension: `(x - mean) / sqrt(var + eps) * gamma + beta`,
    /// with the biased variance (PyTorch's definition).
    fn layer_norm(&self, x: &Tensor, gamma: &Tensor, beta: &Tensor, eps: f32) -> Result<Tensor>;
    /// An activation applied to every value.
    fn activation(&self, x: &Tensor, activation: Activation) -> Result<Tensor>;
    /// `a + b` (same shapes).
    fn add(&self, a: &Tensor, b: &Tensor) -> Result<Tensor>;
    /// `x * s`.
    fn scale(&self, x: &Tensor, s: f32) -> Result<Tensor>;
    /// Softmax over the last dimension (max-subtracted).
    fn softmax(&self, x: &Tensor) -> Result<Tensor>;
    /// Concatenation along the last dimension.
    fn concat(&self, parts: &[&Tensor]) -> Result<Tensor>;
    /// Rows `indices` of `x` viewed as `rows x cols` (last dimension = cols).
    fn gather_rows(&self, x: &Tensor, indices: &[u32]) -> Result<Tensor>;
    /// `x / max(|x|, 1e-12)` over the last dimension (PyTorch's `F.normalize`).
    fn l2_normalize(&self, x: &Tensor) -> Result<Tensor>;
    /// Fused multi-head attention, see [`Attention`].
    fn attention(
        &self,
        q: &Tensor,
        k: &Tensor,
        v: &Tensor,
        mask: Option<&Tensor>,
        spec: Attention,
    ) -> Result<Tensor>;
    /// Rotary position embedding on tokens `first..` of `x` `[B, n, heads * dh]` with
    /// tables `cos`, `sin` `[n - first, dh]`: `x * cos + rotate_half(x) * sin` per head,
    /// `rotate_half(x) = (-x[dh/2..], x[..dh/2])` (Hugging Face's convention; DINOv3
    /// skips its class and register tokens this way).
    fn rope(
        &self,
        x: &Tensor,
        cos: &Tensor,
        sin: &Tensor,
        heads: usize,
        first: usize,
    ) -> Result<Tensor>;
    /// Bilinear samples of `grid` `[B, H, W, C]` at `points` `[B, N, 2]` given as (x, y)
    /// in grid units with cell centres at integers, clamped to the grid: PyTorch's
    /// `grid_sample(align_corners=False, padding_mode="border")`. Out: `[B, N, C]`.
    fn bilinear(&self, grid: &Tensor, points: &Tensor) -> Result<Tensor>;
    /// Non-overlapping `patch x patch` patches of `images` `[B, C, H, W]` as rows
    /// `[B, (H/patch) (W/patch), C patch^2]` in (channel, row, column) order, so that a
    /// matmul with a Conv2d weight `[D, C, patch, patch]` (trans_b) embeds them.
    fn patchify(&self, images: &Tensor, patch: usize) -> Result<Tensor>;
    /// The `k <= MAX_K` nearest of `points` `[B, N, 3]` to each of `queries` `[B, Q, 3]`
    /// by brute force: `(indices [B, Q, k] on the host, squared distances [B, Q, k])`,
    /// nearest first, ties to the lower index. `k = 1` gives the nearest-neighbour
    /// distances of a Chamfer term.
    fn knn(&self, points: &Tensor, queries: &Tensor, k: usize) -> Result<(Vec<u32>, Tensor)>;
    /// Farthest point sampling of each cloud of `points` `[B, N, 3]` from point `start`:
    /// `[B, count]` indices (ties to the lowest index; godeform-core's definition).
    fn farthest_point_sampling(
        &self,
        points: &Tensor,
        count: usize,
        start: usize,
    ) -> Result<Vec<u32>>;
    /// Submanifold sparse convolution of voxel features `x` `[N, Cin]` over the
    /// neighbour table `nb` with `weight` `[K, Cin, Cout]` and optional `bias` `[Cout]`.
    fn sparse_conv(
        &self,
        x: &Tensor,
        nb: &crate::sparse::NeighborTable,
        weight: &Tensor,
        bias: Option<&Tensor>,
    ) -> Result<Tensor>;
    /// A dense 2D convolution, see [`Conv2d`]. Out: `[height width, Cout]`.
    fn conv2d(
        &self,
        x: &Tensor,
        weight: &Tensor,
        bias: Option<&Tensor>,
        spec: Conv2d,
    ) -> Result<Tensor>;
    /// Max or mean of `x` `[N, C]` over each segment of rows `offsets[s]..offsets[s+1]`:
    /// `[S, C]`, zeros for an empty segment (serialized pooling).
    fn segment_reduce(&self, x: &Tensor, offsets: &[u32], op: Segment) -> Result<Tensor>;
}
