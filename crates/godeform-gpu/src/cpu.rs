//! The CPU backend: gemm for matrix products, rayon for the row-wise kernels.

mod direct_conv;
pub(crate) mod pool;

use std::sync::Arc;

use rayon::prelude::*;

use crate::error::Result;
use crate::ops::{self, Activation, Attention, Backend, Matmul, Segment};
use crate::sparse::NeighborTable;
use crate::tensor::{HostBuf, Storage, Tensor, check_len};
use pool::POOL;

/// The CPU backend, always available.
#[derive(Clone, Copy, Debug, Default)]
pub struct Cpu;

fn host(shape: Vec<usize>, data: Vec<f32>) -> Tensor {
    Tensor {
        shape,
        storage: Storage::Host(Arc::new(HostBuf(data))),
    }
}

/// Runs `f` on a thread of rayon's pool (inline when already on one). The CPU backend's
/// operations are parallel: started from a thread outside the pool, each is injected
/// into it and waited on, a wake-up and a sleep per operation; started from a pool
/// thread they are local jobs. Running a whole network pass this way takes about 12% off
/// `tiny`'s time per image. Results do not change.
pub fn on_pool<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    rayon::scope(|_| f())
}

/// Output rows per task of the image convolution (`conv2d`).
const CONV_ROWS: usize = 256;

/// Values per rayon task in the row-wise and element-wise kernels (32 KiB of f32):
/// smaller tasks cost more in waking and joining threads than the work they split.
const TASK_VALUES: usize = 8192;

/// Rows of `cols` values per rayon task.
fn rows_per_task(cols: usize) -> usize {
    (TASK_VALUES / cols.max(1)).max(1)
}
/// Queries per block in attention: the block's scores (`QUERY_BLOCK x nk`) are the
/// only scores held at a time. (Blocks sized to keep the scores in L2, 16 rows for the
/// aggregation's 2048 keys, made tiny slower: more, smaller products.)
const QUERY_BLOCK: usize = 64;

/// `dst = lhs * rhs` (or `dst += lhs * rhs` when `accumulate`) for strided f32 matrices with gemm: `lhs` is `m x k`
/// with strides `(lhs_rs, lhs_cs)`, `rhs` is `k x n` with `(rhs_rs, rhs_cs)`, `dst` is
/// `m x n` with row stride `dst_rs` and unit column stride.
///
/// # Safety
/// The pointers must cover the matrices their strides describe, and `dst` must not
/// alias the inputs.
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_into(
    m: usize,
    n: usize,
    k: usize,
    dst: *mut f32,
    dst_rs: usize,
    lhs: *const f32,
    lhs_rs: usize,
    lhs_cs: usize,
    rhs: *const f32,
    rhs_rs: usize,
    rhs_cs: usize,
    parallel: bool,
    accumulate: bool,
) {
    let parallelism = if parallel {
        gemm::Parallelism::Rayon(0)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: forwarded from the caller.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            1,
            dst_rs as isize,
            accumulate,
            lhs,
            lhs_cs as isize,
            lhs_rs as isize,
            rhs,
            rhs_cs as isize,
            rhs_rs as isize,
            if accumulate { 1.0 } else { 0.0 },
            1.0,
            false,
            false,
            false,
            parallelism,
        )
    }
}

/// A vector of `len` values written by `write` through the pointer it is given: a
/// product of inner dimension `k` into a fresh buffer, without first zeroing it (zeros
/// when `k` or `len` is 0, where there is no product to run).
///
/// # Safety
/// When `k` and `len` are positive, `write` must initialise all `len` values.
unsafe fn written_by_gemm(len: usize, k: usize, write: impl FnOnce(*mut f32)) -> Vec<f32> {
    if len == 0 || k == 0 {
        return vec![0.0; len];
    }
    let mut out = POOL.with_capacity(len);
    write(out.as_mut_ptr());
    // SAFETY: `write` initialised the `len` values (the caller's contract).
    unsafe { out.set_len(len) };
    out
}

impl Backend for Cpu {
    fn name(&self) -> String {
        format!("CPU ({} threads)", rayon::current_num_threads())
    }

    fn upload(&self, data: &[f32], shape: &[usize]) -> Result<Tensor> {
        check_len("upload", shape, data.len())?;
        Ok(host(shape.to_vec(), data.to_vec()))
    }

    fn is_software(&self) -> bool {
        false
    }

    fn synchronize(&self) -> Result<()> {
        Ok(())
    }
    fn gpu_counts(&self) -> Option<crate::ops::GpuCounts> {
        None
    }

    fn download(&self, t: &Tensor) -> Result<Vec<f32>> {
        Ok(t.host("download")?.to_vec())
    }

    fn matmul(
        &self,
        a: &Tensor,
        b: &Tensor,
        bias: Option<&Tensor>,
        spec: Matmul,
    ) -> Result<Tensor> {
        let d = spec.dims(a, b, bias)?;
        let (av, bv) = (a.host("matmul")?, b.host("matmul")?);
        let bias = bias.map(|t| t.host("matmul")).transpose()?;
        // Strides (in elements) of op(A) as m x k and op(B) as k x n.
        let (a_rs, a_cs) = if spec.trans_a { (1, d.m) } else { (d.k, 1) };
        let (b_rs, b_cs) = if spec.trans_b { (1, d.k) } else { (d.n, 1) };
        // SAFETY: each batch's slices cover m*k, k*n and m*n values with these strides
        // (checked by `dims`), the output does not alias the inputs, and the products
        // write all batch*m*n outputs.
        let mut out = unsafe {
            written_by_gemm(d.batch * d.m * d.n, d.k, |dst| {
                for bi in 0..d.batch {
                    let b_off = if d.b_batched { bi * d.k * d.n } else { 0 };
                    gemm_into(
                        d.m,
                        d.n,
                        d.k,
                        dst.add(bi * d.m * d.n),
                        d.n,
                        av[bi * d.m * d.k..(bi + 1) * d.m * d.k].as_ptr(),
                        a_rs,
                        a_cs,
                        bv[b_off..b_off + d.k * d.n].as_ptr(),
                        b_rs,
                        b_cs,
                        true,
                        false,
                    );
                }
            })
        };
        // Without a bias or an activation there is nothing to do (and no tasks to wake).
        if bias.is_some() || spec.activation != Activation::None {
            out.par_chunks_mut(d.n.max(1))
                .with_min_len(rows_per_task(d.n))
                .for_each(|row| {
                    if let Some(b) = bias {
                        row.iter_mut().zip(b).for_each(|(v, b)| *v += b);
                    }
                    spec.activation.apply_all(row);
                });
        }
        Ok(host(d.out_shape, out))
    }

    fn l2_normalize(&self, x: &Tensor) -> Result<Tensor> {
        let (_, cols) = x.rows_cols("l2_normalize")?;
        let xv = x.host("l2_normalize")?;
        let mut out = POOL.zeroed(xv.len());
        out.par_chunks_mut(cols.max(1))
            .zip(xv.par_chunks(cols.max(1)))
            .with_min_len(rows_per_task(cols))
            .for_each(|(o, r)| {
                let inv = 1.0 / r.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
                for (o, &v) in o.iter_mut().zip(r) {
                    *o = v * inv;
                }
            });
        Ok(host(x.shape.clone(), out))
    }

    fn attention(
        &self,
        q: &Tensor,
        k: &Tensor,
        v: &Tensor,
        mask: Option<&Tensor>,
        spec: Attention,
    ) -> Result<Tensor> {
        const OP: &str = "attention";
        let d = spec.dims(q, k, v, mask)?;
        let (qv, kv, vv) = (q.host(OP)?, k.host(OP)?, v.host(OP)?);
        let mask = mask.map(|m| m.host(OP)).transpose()?;
        let h = spec.heads;
        let scale = spec.scale_for(d.dq);
        let (q_rs, v_rs) = (h * d.dq, h * d.dv);
        let mut out = POOL.zeroed(d.batch * d.nq * v_rs);
        // One task per (batch, head, block of queries); each writes its own output rows.
        let blocks = d.nq.div_ceil(QUERY_BLOCK);
        let tasks: Vec<(usize, usize, usize)> = (0..d.batch)
            .flat_map(|b| (0..h).flat_map(move |hh| (0..blocks).map(move |qb| (b, hh, qb))))
            .collect();
        let results: Vec<(usize, usize, usize, Vec<f32>)> = tasks
            .into_par_iter()
            .map(|(b, hh, qb)| {
                let q0 = qb * QUERY_BLOCK;
                let rows = QUERY_BLOCK.min(d.nq - q0);
                // SAFETY: q rows q0.. of head hh (rows x dq, row stride h*dq), k of head hh
                // read transposed (dq x nk), all within the checked tensors; the product
                // writes all rows x nk scores.
                let mut scores = unsafe {
                    written_by_gemm(rows * d.nk, d.dq, |dst| {
                        gemm_into(
                            rows,
                            d.nk,
                            d.dq,
                            dst,
                            d.nk,
                            qv.as_ptr().add((b * d.nq + q0) * q_rs + hh * d.dq),
                            q_rs,
                            1,
                            kv.as_ptr().add(b * d.nk * q_rs + hh * d.dq),
                            1,
                            q_rs,
                            false,
                            false,
                        )
                    })
                };
                let key_mask = mask.map(|m| &m[b * d.nk..(b + 1) * d.nk]);
                // Each row's weights unnormalised; its output is scaled by `inv` below.
                let inv: Vec<f32> = scores
                    .chunks_mut(d.nk.max(1))
                    .map(|row| crate::math::attention_weights(row, scale, key_mask))
                    .collect();
                // SAFETY: the weights (rows x nk) and v of head hh (nk x dv, row stride
                // h*dv); the product writes all rows x dv values.
                let mut block = unsafe {
                    written_by_gemm(rows * d.dv, d.nk, |dst| {
                        gemm_into(
                            rows,
                            d.dv,
                            d.nk,
                            dst,
                            d.dv,
                            scores.as_ptr(),
                            d.nk,
                            1,
                            vv.as_ptr().add(b * d.nk * v_rs + hh * d.dv),
                            v_rs,
                            1,
                            false,
                            false,
                        )
                    })
                };
                for (row, inv) in block.chunks_mut(d.dv.max(1)).zip(inv) {
                    row.iter_mut().for_each(|v| *v *= inv);
                }
                (b, hh, q0, block)
            })
            .collect();
        for (b, hh, q0, block) in results {
            for (r, vals) in block.chunks(d.dv.max(1)).enumerate() {
                let o = (b * d.nq + q0 + r) * v_rs + hh * d.dv;
                out[o..o + d.dv].copy_from_slice(vals);
            }
        }
        Ok(host(vec![d.batch, d.nq, v_rs], out))
    }

    fn rope(
        &self,
        x: &Tensor,
        cos: &Tensor,
        sin: &Tensor,
        heads: usize,
        first: usize,
    ) -> Result<Tensor> {
        let (n, dh) = ops::check_rope(x, cos, sin, heads, first)?;
        let (xv, c, s) = (x.host("rope")?, cos.host("rope")?, sin.host("rope")?);
        let half = dh / 2;
        let mut out = xv.to_vec();
        out.par_chunks_mut(heads * dh)
            .enumerate()
            .with_min_len(rows_per_task(heads * dh))
            .for_each(|(row, o)| {
                let token = row % n;
                if token < first {
                    return;
                }
                let t = (token - first) * dh;
                let xr = &xv[row * heads * dh..(row + 1) * heads * dh];
                let (c, s) = (&c[t..t + dh], &s[t..t + dh]);
                // The two halves without a branch, so that the loop vectorises:
                // `x c - y s` equals `x c + (-y) s` bit for bit.
                for (xh, oh) in xr.chunks_exact(dh).zip(o.chunks_exact_mut(dh)) {
                    let (x1, x2) = xh.split_at(half);
                    let (o1, o2) = oh.split_at_mut(half);
                    for i in 0..half {
                        o1[i] = x1[i] * c[i] - x2[i] * s[i];
                        o2[i] = x2[i] * c[half + i] + x1[i] * s[half + i];
                    }
                }
            });
        Ok(host(x.shape.clone(), out))
    }

    fn layer_norm(&self, x: &Tensor, gamma: &Tensor, beta: &Tensor, eps: f32) -> Result<Tensor> {
        let (_, cols) = ops::check_norm_params(x, gamma, beta)?;
        let (xv, g, b) = (
            x.host("layer_norm")?,
            gamma.host("layer_norm")?,
            beta.host("layer_norm")?,
        );
        let mut out = POOL.zeroed(xv.len());
        out.par_chunks_mut(cols.max(1))
            .zip(xv.par_chunks(cols.max(1)))
            .with_min_len(rows_per_task(cols))
            .for_each(|(o, r)| crate::math::layer_norm_row(o, r, g, b, eps));
        Ok(host(x.shape.clone(), out))
    }

    fn activation(&self, x: &Tensor, activation: Activation) -> Result<Tensor> {
        // In chunks through `apply_all`, which has an AVX2 copy: the same values as
        // `apply` one by one (no fused multiply-adds), in 8 lanes instead of 4.
        let mut out = x.host("activation")?.to_vec();
        out.par_chunks_mut(TASK_VALUES)
            .for_each(|chunk| activation.apply_all(chunk));
        Ok(host(x.shape.clone(), out))
    }

    fn add(&self, a: &Tensor, b: &Tensor) -> Result<Tensor> {
        ops::same_shape("add", a, b)?;
        let out = a
            .host("add")?
            .par_iter()
            .zip(b.host("add")?)
            .with_min_len(TASK_VALUES)
            .map(|(x, y)| x + y)
            .collect();
        Ok(host(a.shape.clone(), out))
    }

    fn scale(&self, x: &Tensor, s: f32) -> Result<Tensor> {
        let out = x
            .host("scale")?
            .par_iter()
            .with_min_len(TASK_VALUES)
            .map(|&v| v * s)
            .collect();
        Ok(host(x.shape.clone(), out))
    }

    fn softmax(&self, x: &Tensor) -> Result<Tensor> {
        let (_, cols) = x.rows_cols("softmax")?;
        let xv = x.host("softmax")?;
        let mut out = POOL.zeroed(xv.len());
        out.par_chunks_mut(cols.max(1))
            .zip(xv.par_chunks(cols.max(1)))
            .with_min_len(rows_per_task(cols))
            .for_each(|(o, r)| {
                o.copy_from_slice(r);
                crate::math::softmax_in_place(o);
            });
        Ok(host(x.shape.clone(), out))
    }

    fn concat(&self, parts: &[&Tensor]) -> Result<Tensor> {
        let shape = ops::concat_shape(parts)?;
        let cols = shape[shape.len() - 1];
        let rows: usize = shape[..shape.len() - 1].iter().product();
        let mut out = POOL.with_capacity(rows * cols);
        // SAFETY: every value is written below (each row is the parts' rows side by
        // side, and their widths add up to `cols`), before `out` is read.
        #[allow(clippy::uninit_vec)]
        unsafe {
            out.set_len(rows * cols)
        };
        let parts = parts
            .iter()
            .map(|p| Ok((p.rows_cols("concat")?.1, p.host("concat")?)))
            .collect::<Result<Vec<_>>>()?;
        out.par_chunks_mut(cols.max(1))
            .enumerate()
            .with_min_len(rows_per_task(cols))
            .for_each(|(r, row)| {
                let mut offset = 0;
                for (pc, pv) in &parts {
                    row[offset..offset + pc].copy_from_slice(&pv[r * pc..(r + 1) * pc]);
                    offset += pc;
                }
            });
        Ok(host(shape, out))
    }

    fn gather_rows(&self, x: &Tensor, indices: &[u32]) -> Result<Tensor> {
        let (rows, cols) = x.rows_cols("gather_rows")?;
        ops::check_rows(indices, rows)?;
        let xv = x.host("gather_rows")?;
        let mut out = POOL.with_capacity(indices.len() * cols);
        for &i in indices {
            out.extend_from_slice(&xv[i as usize * cols..(i as usize + 1) * cols]);
        }
        Ok(host(vec![indices.len(), cols], out))
    }

    fn bilinear(&self, grid: &Tensor, points: &Tensor) -> Result<Tensor> {
        let (b, h, w, c, n) = ops::check_bilinear(grid, points)?;
        let (g, p) = (grid.host("bilinear")?, points.host("bilinear")?);
        let mut out = POOL.zeroed(b * n * c);
        out.par_chunks_mut(c.max(1))
            .enumerate()
            .with_min_len(rows_per_task(c))
            .for_each(|(pt, o)| {
                let base = (pt / n.max(1)) * h * w;
                let x = p[pt * 2].clamp(0.0, (w - 1) as f32);
                let y = p[pt * 2 + 1].clamp(0.0, (h - 1) as f32);
                let (x0, y0) = (x.floor() as usize, y.floor() as usize);
                let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
                let (fx, fy) = (x - x0 as f32, y - y0 as f32);
                let at = |yy: usize, xx: usize| {
                    &g[(base + yy * w + xx) * c..(base + yy * w + xx + 1) * c]
                };
                let (v00, v01, v10, v11) = (at(y0, x0), at(y0, x1), at(y1, x0), at(y1, x1));
                for ch in 0..c {
                    o[ch] = (v00[ch] * (1.0 - fx) + v01[ch] * fx) * (1.0 - fy)
                        + (v10[ch] * (1.0 - fx) + v11[ch] * fx) * fy;
                }
            });
        Ok(host(vec![b, n, c], out))
    }

    fn patchify(&self, images: &Tensor, patch: usize) -> Result<Tensor> {
        let (b, c, h, w) = ops::check_patchify(images, patch)?;
        let img = images.host("patchify")?;
        let (pw, patches, cols) = (w / patch, (h / patch) * (w / patch), c * patch * patch);
        let mut out = POOL.zeroed(b * patches * cols);
        out.par_chunks_mut(cols.max(1))
            .enumerate()
            .with_min_len(rows_per_task(cols))
            .for_each(|(row, o)| {
                let (bi, pi) = (row / patches, row % patches);
                let (py, px) = (pi / pw, pi % pw);
                for ch in 0..c {
                    for ky in 0..patch {
                        let src = ((bi * c + ch) * h + py * patch + ky) * w + px * patch;
                        o[(ch * patch + ky) * patch..(ch * patch + ky + 1) * patch]
                            .copy_from_slice(&img[src..src + patch]);
                    }
                }
            });
        Ok(host(vec![b, patches, cols], out))
    }

    fn knn(&self, points: &Tensor, queries: &Tensor, k: usize) -> Result<(Vec<u32>, Tensor)> {
        let (b, n, q) = ops::check_knn(points, queries, k)?;
        let (pv, qv) = (
            godeform_core::geometry::cloud::points_from_flat(points.host("knn")?),
            godeform_core::geometry::cloud::points_from_flat(queries.host("knn")?),
        );
        let (pv, qv) = (pv?, qv?);
        let (mut idx, mut dist) = (Vec::with_capacity(b * q * k), Vec::with_capacity(b * q * k));
        for bi in 0..b {
            let r = godeform_core::geometry::neighbors::knn(
                &pv[bi * n..(bi + 1) * n],
                &qv[bi * q..(bi + 1) * q],
                k,
            )?;
            idx.extend(r.indices);
            dist.extend(r.sq_dists);
        }
        Ok((idx, host(vec![b, q, k], dist)))
    }

    fn farthest_point_sampling(
        &self,
        points: &Tensor,
        count: usize,
        start: usize,
    ) -> Result<Vec<u32>> {
        let (b, n) = ops::check_fps(points, count, start)?;
        let pv = godeform_core::geometry::cloud::points_from_flat(
            points.host("farthest_point_sampling")?,
        )?;
        let mut out = Vec::with_capacity(b * count);
        for bi in 0..b {
            out.extend(godeform_core::geometry::sampling::farthest_point_sampling(
                &pv[bi * n..(bi + 1) * n],
                count,
                start,
            )?);
        }
        Ok(out)
    }

    fn sparse_conv(
        &self,
        x: &Tensor,
        nb: &NeighborTable,
        weight: &Tensor,
        bias: Option<&Tensor>,
    ) -> Result<Tensor> {
        let (cin, cout) = ops::check_sparse_conv(x, nb, weight, bias)?;
        let (xv, wv) = (x.host("sparse_conv")?, weight.host("sparse_conv")?);
        let n = nb.n;
        let mut out = POOL.zeroed(n * cout);
        if let Some(b) = bias {
            let b = b.host("sparse_conv")?;
            out.par_chunks_mut(cout.max(1))
                .with_min_len(rows_per_task(cout))
                .for_each(|row| row.copy_from_slice(b));
        }
        // One product per kernel offset over the rows that have a neighbour there: their
        // neighbours' inputs gathered into `[pairs, Cin]` times the offset's `[Cin, Cout]`
        // weights. On a surface about 10 of the 27 offsets of a voxel are occupied, so
        // this does only the occupied pairs' work (one `[rows, k Cin]` product over all
        // offsets, zeros where absent, did k offsets' work). The products run in
        // parallel; their rows are added into the output in offset order, so the result
        // does not depend on the thread count.
        let mut pairs: Vec<(Vec<u32>, Vec<u32>)> = vec![(Vec::new(), Vec::new()); nb.k];
        for (r, neighbours) in nb.table.chunks_exact(nb.k.max(1)).enumerate() {
            for (t, &j) in neighbours.iter().enumerate() {
                if let Ok(j) = u32::try_from(j) {
                    pairs[t].0.push(r as u32);
                    pairs[t].1.push(j);
                }
            }
        }
        let products: Vec<Vec<f32>> = pairs
            .par_iter()
            .enumerate()
            .map(|(t, (_, sources))| {
                let mut gathered = Vec::with_capacity(sources.len() * cin);
                for &j in sources {
                    gathered.extend_from_slice(&xv[j as usize * cin..(j as usize + 1) * cin]);
                }
                // SAFETY: gathered is pairs x Cin, the offset's weights are the Cin x Cout
                // block t of the row-major [k, Cin, Cout] weight, and the product writes
                // all pairs x Cout values.
                unsafe {
                    written_by_gemm(sources.len() * cout, cin, |dst| {
                        gemm_into(
                            sources.len(),
                            cout,
                            cin,
                            dst,
                            cout,
                            gathered.as_ptr(),
                            cin,
                            1,
                            wv.as_ptr().add(t * cin * cout),
                            cout,
                            1,
                            false,
                            false,
                        )
                    })
                }
            })
            .collect();
        for ((rows, _), product) in pairs.iter().zip(&products) {
            for (&r, p) in rows.iter().zip(product.chunks_exact(cout.max(1))) {
                for (o, v) in out[r as usize * cout..(r as usize + 1) * cout]
                    .iter_mut()
                    .zip(p)
                {
                    *o += v;
                }
            }
        }
        Ok(host(vec![n, cout], out))
    }

    /// Directly from the image where the CPU and the channel count allow
    /// (`direct_conv`). Otherwise over a padded buffer: the image zero-padded by
    /// `p = d (k - 1) / 2` on every side and stored with rows of `w + 2p` pixels, the
    /// output computed on that wider grid (its extra columns dropped at the end), where
    /// each kernel offset's inputs for a run of output rows are one contiguous block of
    /// the buffer. Each block of `CONV_ROWS` output rows (one task) copies its k^2
    /// offsets' blocks side by side and runs one product of inner dimension k^2 Cin.
    fn conv2d(
        &self,
        x: &Tensor,
        weight: &Tensor,
        bias: Option<&Tensor>,
        spec: ops::Conv2d,
    ) -> Result<Tensor> {
        let (k, cin, cout) = spec.dims(x, weight, bias)?;
        let (xv, wv) = (x.host("conv2d")?, weight.host("conv2d")?);
        let (h, w, d) = (spec.height, spec.width, spec.dilation);
        let bias = bias.map(|b| b.host("conv2d")).transpose()?;
        // Every value of `dst` set to its channel's bias, or 0.
        let with_bias = |dst: &mut [f32]| match bias {
            Some(b) => dst
                .chunks_exact_mut(cout)
                .for_each(|row| row.copy_from_slice(b)),
            None => dst.fill(0.0),
        };
        if let Some(conv) = direct_conv::Conv::new(xv, wv, (h, w), k, d, cin, cout) {
            // Whole image rows per task, about CONV_ROWS pixels.
            let rows = CONV_ROWS.div_ceil(w).max(1);
            let mut out = POOL.with_capacity(h * w * cout);
            // SAFETY: every task sets all of its values (`with_bias`) before it adds in.
            #[allow(clippy::uninit_vec)]
            unsafe {
                out.set_len(h * w * cout)
            };
            out.par_chunks_mut(rows * w * cout)
                .enumerate()
                .for_each(|(task, dst)| {
                    with_bias(dst);
                    conv.rows(task * rows, dst);
                    spec.activation.apply_all(dst);
                });
            return Ok(host(vec![h * w, cout], out));
        }
        let p = d * (k / 2);
        let wp = w + 2 * p;
        // Rows h + 2p, and 2p pixels more: the last offset's block runs past the last row.
        let mut padded = POOL.zeroed(((h + 2 * p) * wp + 2 * p) * cin);
        padded[p * wp * cin..]
            .par_chunks_mut(wp * cin)
            .take(h)
            .zip(xv.par_chunks(w * cin))
            .for_each(|(row, src)| row[p * cin..(p + w) * cin].copy_from_slice(src));
        let rows = h * wp;
        let mut wide = POOL.zeroed(rows * cout);
        let k2 = k * k;
        // Blocks of CONV_ROWS output rows, one per task, each in cache while it is made.
        wide.par_chunks_mut(CONV_ROWS * cout.max(1))
            .enumerate()
            .for_each(|(block, dst)| {
                let first = block * CONV_ROWS;
                let m = dst.len() / cout.max(1);
                with_bias(dst);
                if cin == 0 || cout == 0 {
                    return;
                }
                // The block's k^2 shifted inputs side by side, `[m, k^2 Cin]` (offset-major,
                // as the weights' rows), so that one product with inner dimension k^2 Cin
                // does the block.
                let mut cols = vec![0f32; m * k2 * cin];
                for t in 0..k2 {
                    let offset = ((t / k) * d * wp + (t % k) * d) * cin;
                    let src = &padded[first * cin + offset..];
                    for r in 0..m {
                        cols[(r * k2 + t) * cin..(r * k2 + t + 1) * cin]
                            .copy_from_slice(&src[r * cin..(r + 1) * cin]);
                    }
                }
                // SAFETY: `cols` is m x k^2 Cin, the weights k^2 Cin x Cout (row-major
                // [k^2, Cin, Cout]), and `dst` m x Cout, not aliased.
                unsafe {
                    gemm_into(
                        m,
                        cout,
                        k2 * cin,
                        dst.as_mut_ptr(),
                        cout,
                        cols.as_ptr(),
                        k2 * cin,
                        1,
                        wv.as_ptr(),
                        cout,
                        1,
                        false,
                        true,
                    )
                }
            });
        let mut out = POOL.zeroed(h * w * cout);
        out.par_chunks_mut(w * cout)
            .zip(wide.par_chunks(wp * cout))
            .for_each(|(dst, src)| {
                dst.copy_from_slice(&src[..w * cout]);
                spec.activation.apply_all(dst);
            });
        POOL.keep(padded);
        POOL.keep(wide);
        Ok(host(vec![h * w, cout], out))
    }

    fn segment_reduce(&self, x: &Tensor, offsets: &[u32], op: Segment) -> Result<Tensor> {
        let (rows, c) = x.rows_cols("segment_reduce")?;
        ops::check_segments(offsets, rows)?;
        let xv = x.host("segment_reduce")?;
        let segments = offsets.len() - 1;
        let mut out = POOL.zeroed(segments * c);
        out.par_chunks_mut(c.max(1))
            .enumerate()
            .with_min_len(rows_per_task(c))
            .for_each(|(s, o)| {
                let (start, end) = (offsets[s] as usize, offsets[s + 1] as usize);
                if start == end {
                    return;
                }
                o.copy_from_slice(&xv[start * c..(start + 1) * c]);
                for r in start + 1..end {
                    for (acc, &v) in o.iter_mut().zip(&xv[r * c..(r + 1) * c]) {
                        *acc = match op {
                            Segment::Max => acc.max(v),
                            Segment::Mean => *acc + v,
                        };
                    }
                }
                if op == Segment::Mean {
                    let count = (end - start) as f32;
                    o.iter_mut().for_each(|v| *v /= count);
                }
            });
        Ok(host(vec![segments, c], out))
    }
}
