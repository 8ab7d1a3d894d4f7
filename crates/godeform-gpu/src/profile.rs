//! Profiling: a [`Backend`] that counts the floating-point work it is asked for while
//! another backend does it, and a stage log that times the network's stages (the
//! backend is synchronised at every mark, so times are the stages' own).
//!
//! FLOPs counted: matmul `2 batch m n k`, attention `2 B heads nq nk (dq + dv)`
//! (propagation is attention), sparse convolution `2 pairs Cin Cout` over the occupied
//! neighbour pairs, k-NN `8 B N Q` (3 differences, 3 products, 2 sums per pair). Row
//! kernels (norms, activations, gathers) are memory-bound and not counted.
//!
//! With [`Counting::timing`] it also times every operation, synchronising the backend
//! after each one: on the CPU backend, which runs each operation to completion, that is
//! the operation's own time; on a GPU it adds one submission per operation.

use std::sync::Arc;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use crate::error::Result;
use crate::ops::{Activation, Attention, Backend, Matmul, Segment};
use crate::sparse::NeighborTable;
use crate::tensor::Tensor;

/// A backend that forwards every operation to `inner` and counts its FLOPs.
pub struct Counting {
    inner: Arc<dyn Backend>,
    flops: AtomicU64,
    /// Per-operation totals, when timing (see [`Counting::timing`]).
    ops: Option<Mutex<Vec<OpTime>>>,
}

/// One operation's totals: how often it ran and for how long.
#[derive(Clone, Debug, PartialEq)]
pub struct OpTime {
    /// The [`Backend`] method's name.
    pub op: &'static str,
    /// Calls.
    pub calls: u64,
    /// Wall time, seconds, the backend synchronised after each call.
    pub seconds: f64,
}

impl Counting {
    /// Wraps `inner`.
    pub fn new(inner: Arc<dyn Backend>) -> Counting {
        Counting {
            inner,
            flops: AtomicU64::new(0),
            ops: None,
        }
    }

    /// Wraps `inner`, and times every operation.
    pub fn timing(inner: Arc<dyn Backend>) -> Counting {
        Counting {
            ops: Some(Mutex::new(Vec::new())),
            ..Counting::new(inner)
        }
    }

    /// FLOPs counted so far.
    pub fn flops(&self) -> u64 {
        self.flops.load(Ordering::Relaxed)
    }

    /// Per-operation totals so far (empty unless timing).
    pub fn op_times(&self) -> Vec<OpTime> {
        self.ops
            .as_ref()
            .and_then(|o| o.lock().ok().map(|o| o.clone()))
            .unwrap_or_default()
    }

    fn add(&self, n: usize) {
        self.flops.fetch_add(n as u64, Ordering::Relaxed);
    }

    /// Runs `f` as operation `op`, timed when timing.
    fn timed<T>(&self, op: &'static str, f: impl FnOnce() -> Result<T>) -> Result<T> {
        let Some(ops) = &self.ops else {
            return f();
        };
        let start = Instant::now();
        let out = f()?;
        self.inner.synchronize()?;
        let seconds = start.elapsed().as_secs_f64();
        if let Ok(mut ops) = ops.lock() {
            match ops.iter_mut().find(|t| t.op == op) {
                Some(t) => {
                    t.calls += 1;
                    t.seconds += seconds;
                }
                None => ops.push(OpTime {
                    op,
                    calls: 1,
                    seconds,
                }),
            }
        }
        Ok(out)
    }
}

/// `after - before`, per operation, those that ran.
fn op_times_since(before: &[OpTime], after: &[OpTime]) -> Vec<OpTime> {
    after
        .iter()
        .filter_map(|a| {
            let b = before.iter().find(|b| b.op == a.op);
            let calls = a.calls - b.map_or(0, |b| b.calls);
            (calls > 0).then(|| OpTime {
                op: a.op,
                calls,
                seconds: a.seconds - b.map_or(0.0, |b| b.seconds),
            })
        })
        .collect()
}

impl Backend for Counting {
    fn name(&self) -> String {
        self.inner.name()
    }
    fn upload(&self, data: &[f32], shape: &[usize]) -> Result<Tensor> {
        self.inner.upload(data, shape)
    }
    fn is_software(&self) -> bool {
        self.inner.is_software()
    }
    fn synchronize(&self) -> Result<()> {
        self.inner.synchronize()
    }
    fn gpu_counts(&self) -> Option<crate::ops::GpuCounts> {
        self.inner.gpu_counts()
    }
    fn download(&self, t: &Tensor) -> Result<Vec<f32>> {
        self.inner.download(t)
    }
    fn matmul(
        &self,
        a: &Tensor,
        b: &Tensor,
        bias: Option<&Tensor>,
        spec: Matmul,
    ) -> Result<Tensor> {
        let d = spec.dims(a, b, bias)?;
        self.add(2 * d.batch * d.m * d.n * d.k);
        self.timed("matmul", || self.inner.matmul(a, b, bias, spec))
    }
    fn layer_norm(&self, x: &Tensor, gamma: &Tensor, beta: &Tensor, eps: f32) -> Result<Tensor> {
        self.timed("layer_norm", || self.inner.layer_norm(x, gamma, beta, eps))
    }
    fn activation(&self, x: &Tensor, activation: Activation) -> Result<Tensor> {
        self.timed("activation", || self.inner.activation(x, activation))
    }
    fn add(&self, a: &Tensor, b: &Tensor) -> Result<Tensor> {
        self.timed("add", || self.inner.add(a, b))
    }
    fn scale(&self, x: &Tensor, s: f32) -> Result<Tensor> {
        self.timed("scale", || self.inner.scale(x, s))
    }
    fn softmax(&self, x: &Tensor) -> Result<Tensor> {
        self.timed("softmax", || self.inner.softmax(x))
    }
    fn concat(&self, parts: &[&Tensor]) -> Result<Tensor> {
        self.timed("concat", || self.inner.concat(parts))
    }
    fn gather_rows(&self, x: &Tensor, indices: &[u32]) -> Result<Tensor> {
        self.timed("gather_rows", || self.inner.gather_rows(x, indices))
    }
    fn l2_normalize(&self, x: &Tensor) -> Result<Tensor> {
        self.timed("l2_normalize", || self.inner.l2_normalize(x))
    }
    fn attention(
        &self,
        q: &Tensor,
        k: &Tensor,
        v: &Tensor,
        mask: Option<&Tensor>,
        spec: Attention,
    ) -> Result<Tensor> {
        let d = spec.dims(q, k, v, mask)?;
        self.add(2 * d.batch * spec.heads * d.nq * d.nk * (d.dq + d.dv));
        self.timed("attention", || self.inner.attention(q, k, v, mask, spec))
    }
    fn rope(
        &self,
        x: &Tensor,
        cos: &Tensor,
        sin: &Tensor,
        heads: usize,
        first: usize,
    ) -> Result<Tensor> {
        self.timed("rope", || self.inner.rope(x, cos, sin, heads, first))
    }
    fn bilinear(&self, grid: &Tensor, points: &Tensor) -> Result<Tensor> {
        self.timed("bilinear", || self.inner.bilinear(grid, points))
    }
    fn patchify(&self, images: &Tensor, patch: usize) -> Result<Tensor> {
        self.timed("patchify", || self.inner.patchify(images, patch))
    }
    fn knn(&self, points: &Tensor, queries: &Tensor, k: usize) -> Result<(Vec<u32>, Tensor)> {
        let (n, q) = (points.len() / 3, queries.len() / 3);
        let batch = points.shape().first().copied().unwrap_or(1).max(1);
        self.add(8 * n * q / batch);
        self.timed("knn", || self.inner.knn(points, queries, k))
    }
    fn farthest_point_sampling(
        &self,
        points: &Tensor,
        count: usize,
        start: usize,
    ) -> Result<Vec<u32>> {
        self.timed("farthest_point_sampling", || {
            self.inner.farthest_point_sampling(points, count, start)
        })
    }
    fn sparse_conv(
        &self,
        x: &Tensor,
        nb: &NeighborTable,
        weight: &Tensor,
        bias: Option<&Tensor>,
    ) -> Result<Tensor> {
        let pairs = nb.table.iter().filter(|&&j| j >= 0).count();
        let (cin, cout) = (
            weight.shape().get(1).copied().unwrap_or(0),
            weight.shape().get(2).copied().unwrap_or(0),
        );
        self.add(2 * pairs * cin * cout);
        self.timed("sparse_conv", || {
            self.inner.sparse_conv(x, nb, weight, bias)
        })
    }
    fn conv2d(
        &self,
        x: &Tensor,
        weight: &Tensor,
        bias: Option<&Tensor>,
        spec: crate::ops::Conv2d,
    ) -> Result<Tensor> {
        let (k, cin, cout) = spec.dims(x, weight, bias)?;
        self.add(2 * spec.height * spec.width * k * k * cin * cout);
        self.timed("conv2d", || self.inner.conv2d(x, weight, bias, spec))
    }
    fn segment_reduce(&self, x: &Tensor, offsets: &[u32], op: Segment) -> Result<Tensor> {
        self.timed("segment_reduce", || {
            self.inner.segment_reduce(x, offsets, op)
        })
    }
}

/// One timed stage.
#[derive(Clone, Debug, PartialEq)]
pub struct StageTime {
    /// The stage's name.
    pub stage: String,
    /// Wall time, seconds (backend synchronised at both ends).
    pub seconds: f64,
    /// FLOPs counted in it.
    pub flops: u64,
    /// Its operations' times, longest first (empty unless the counter is timing).
    pub ops: Vec<OpTime>,
}

/// Where the current stage began: time, FLOPs and operation totals.
struct Began {
    at: Instant,
    flops: u64,
    ops: Vec<OpTime>,
}

/// Times consecutive stages: [`Profiler::mark`] closes the stage that began at the
/// previous mark (or at [`Profiler::start`]).
pub struct Profiler {
    counter: Arc<Counting>,
    state: Mutex<(Began, Vec<StageTime>)>,
}

impl Profiler {
    /// A profiler over the counting backend the network runs on.
    pub fn new(counter: Arc<Counting>) -> Profiler {
        let began = Profiler::now(&counter);
        Profiler {
            counter,
            state: Mutex::new((began, Vec::new())),
        }
    }

    fn now(counter: &Counting) -> Began {
        Began {
            at: Instant::now(),
            flops: counter.flops(),
            ops: counter.op_times(),
        }
    }

    /// Starts a new stage now, discarding what ran since the last mark.
    pub fn start(&self) -> Result<()> {
        self.counter.synchronize()?;
        if let Ok(mut s) = self.state.lock() {
            s.0 = Profiler::now(&self.counter);
        }
        Ok(())
    }

    /// Ends the current stage under `stage` (stages of the same name add up).
    pub fn mark(&self, stage: &str) -> Result<()> {
        self.counter.synchronize()?;
        let now = Profiler::now(&self.counter);
        if let Ok(mut s) = self.state.lock() {
            let seconds = now.at.duration_since(s.0.at).as_secs_f64();
            let spent = now.flops - s.0.flops;
            let ops = op_times_since(&s.0.ops, &now.ops);
            match s.1.iter_mut().find(|t| t.stage == stage) {
                Some(t) => {
                    t.seconds += seconds;
                    t.flops += spent;
                    t.ops = add_op_times(std::mem::take(&mut t.ops), &ops);
                }
                None => s.1.push(StageTime {
                    stage: stage.to_owned(),
                    seconds,
                    flops: spent,
                    ops: add_op_times(Vec::new(), &ops),
                }),
            }
            s.0 = now;
        }
        Ok(())
    }

    /// The stages so far, and clears them.
    pub fn take(&self) -> Vec<StageTime> {
        self.state
            .lock()
            .map(|mut s| std::mem::take(&mut s.1))
            .unwrap_or_default()
    }
}

/// `total + more`, per operation, longest first.
fn add_op_times(mut total: Vec<OpTime>, more: &[OpTime]) -> Vec<OpTime> {
    for m in more {
        match total.iter_mut().find(|t| t.op == m.op) {
            Some(t) => {
                t.calls += m.calls;
                t.seconds += m.seconds;
            }
            None => total.push(m.clone()),
        }
    }
    total.sort_by(|a, b| b.seconds.total_cmp(&a.seconds));
    total
}
