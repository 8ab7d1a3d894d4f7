//! The wgpu backend: a device context that compiles each kernel once, keeps a pool of
//! storage buffers to reuse instead of allocating per call, and runs the WGSL kernels.
//! Each kernel family's dispatch code is a module beside its WGSL file (`matmul.rs` and
//! `matmul.wgsl`, ...); this module holds the context and the [`Backend`] impl, which
//! forwards to them.

mod attention;
mod bilinear;
mod copy;
mod elementwise;
mod fps;
mod knn;
mod matmul;
mod patchify;
mod rope;
mod rows;
mod segment;
mod sparse_conv;

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, Weak};

use wgpu::util::DeviceExt;

use crate::error::{Error, Result};
use crate::ops::{Activation, Attention, Backend, GpuCounts, Matmul, Segment};
use crate::sparse::NeighborTable;
use crate::tensor::{Storage, Tensor, check_len};

/// The WGSL prelude shared by every kernel.
const COMMON: &str = include_str!("common.wgsl");

/// The kernels: name and WGSL source (without the prelude), each beside its family's
/// dispatch code.
const KERNELS: &[(&str, &str)] = &[
    ("matmul", matmul::SOURCE),
    ("matmul_blocked", matmul::BLOCKED_SOURCE),
    ("elementwise", elementwise::SOURCE),
    ("rows", rows::SOURCE),
    (rows::SUBGROUP_KERNEL, rows::SUBGROUP_SOURCE),
    ("copy", copy::SOURCE),
    ("attention", attention::SOURCE),
    ("attention_wide", attention::WIDE_SOURCE),
    ("rope", rope::SOURCE),
    ("bilinear", bilinear::SOURCE),
    ("patchify", patchify::SOURCE),
    ("knn", knn::SOURCE),
    ("fps", fps::SOURCE),
    ("sparse_conv", sparse_conv::SOURCE),
    ("segment", segment::SOURCE),
];

/// Every kernel's complete WGSL source (prelude included), for validation in tests, and
/// whether it needs the adapter's `subgroups` feature (those kernels run only where the
/// device was opened with it: [`Wgpu::uses_subgroups`]).
pub fn shader_sources() -> Vec<(&'static str, String, bool)> {
    KERNELS
        .iter()
        .map(|(name, src)| {
            (
                *name,
                format!("{COMMON}\n{src}"),
                *name == rows::SUBGROUP_KERNEL,
            )
        })
        .collect()
}

/// Storage buffers are allocated in power-of-two sizes (at least this many bytes), so
/// that a freed buffer can serve the next request of its size class.
const MIN_BUFFER_BYTES: u64 = 256;

/// At most this many dispatches are recorded before they are submitted.
const MAX_BATCH: usize = 256;

/// Dispatches recorded into one command encoder since the last submission. They are
/// submitted together by a download, an upload, a synchronisation, or when
/// [`MAX_BATCH`] are waiting: one submission per stage of the network rather than one per
/// kernel.
#[derive(Default)]
struct Batch {
    encoder: Option<wgpu::CommandEncoder>,
    /// The kernels recorded, in order (for the error message of a failed submission).
    kernels: Vec<&'static str>,
    /// The kernels' parameters, the i-th at byte `i * PARAMS_STRIDE`: written into
    /// [`Wgpu::params`] just before the batch is submitted (a queue write lands before
    /// the next submission's commands and after the previous submission's).
    params: Vec<u8>,
}

/// Bytes between two dispatches' parameters in [`Wgpu::params`]: the most a kernel's
/// parameters take, and a multiple of every adapter's uniform offset alignment (at most
/// 256 bytes by the WebGPU limits).
const PARAMS_STRIDE: usize = 256;

/// What the backend has asked of the driver so far ([`GpuCounts`]).
#[derive(Default)]
struct Counters {
    dispatches: AtomicU64,
    submissions: AtomicU64,
    storage_buffers: AtomicU64,
    tables: AtomicU64,
    readbacks: AtomicU64,
}

impl Counters {
    fn bump(counter: &AtomicU64) {
        counter.fetch_add(1, Ordering::Relaxed);
    }
}

/// Freed buffers by size class.
#[derive(Default)]
struct Pool {
    free: HashMap<u64, Vec<wgpu::Buffer>>,
}

/// A storage buffer owned by a tensor; it goes back to the pool when dropped.
#[derive(Debug)]
pub(crate) struct GpuBuffer {
    buffer: Option<wgpu::Buffer>,
    /// Number of f32 values in use (the buffer may be larger).
    len: usize,
    pool: Weak<Mutex<Pool>>,
}

impl GpuBuffer {
    fn raw(&self) -> Result<&wgpu::Buffer> {
        self.buffer
            .as_ref()
            .ok_or_else(|| Error::Gpu("buffer used after release".into()))
    }
}

impl Drop for GpuBuffer {
    fn drop(&mut self) {
        if let (Some(buffer), Some(pool)) = (self.buffer.take(), self.pool.upgrade())
            && let Ok(mut pool) = pool.lock()
        {
            pool.free.entry(buffer.size()).or_default().push(buffer);
        }
    }
}

impl std::fmt::Debug for Pool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Pool({} size classes)", self.free.len())
    }
}

/// Whether subgroup kernels may be used, from `GODEFORM_GPU_SUBGROUPS` (`None`: unset).
fn subgroups_setting(value: Option<&str>) -> Result<bool> {
    match value {
        None | Some("1") => Ok(true),
        Some("0") => Ok(false),
        Some(v) => Err(Error::Gpu(format!(
            "GODEFORM_GPU_SUBGROUPS={v:?}: expected 0 (plain kernels) or 1 (subgroup kernels where the adapter has them)"
        ))),
    }
}

/// The wgpu backend on one adapter.
pub struct Wgpu {
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    limits: wgpu::Limits,
    pipelines: Mutex<HashMap<&'static str, Arc<wgpu::ComputePipeline>>>,
    pool: Arc<Mutex<Pool>>,
    /// A 4-byte buffer bound where a kernel's optional input is absent.
    dummy: wgpu::Buffer,
    /// The uniform buffer of a batch's kernel parameters ([`Batch::params`]).
    params: wgpu::Buffer,
    batch: Mutex<Batch>,
    counters: Counters,
    /// Whether the device was opened with the `subgroups` feature, so that kernels with a
    /// subgroup variant take it.
    subgroups: bool,
}

impl std::fmt::Debug for Wgpu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Wgpu({})", self.info.name)
    }
}

impl Wgpu {
    /// Opens the first adapter wgpu finds (a real GPU first; software adapters such as
    /// Mesa's lavapipe only when `allow_software`), with subgroup kernels where the
    /// adapter has the `subgroups` feature, unless `GODEFORM_GPU_SUBGROUPS=0` (for a
    /// comparison, or a driver whose subgroup operations misbehave; `1` or unset: use
    /// them).
    pub fn new(allow_software: bool) -> Result<Wgpu> {
        let setting = std::env::var("GODEFORM_GPU_SUBGROUPS").ok();
        Wgpu::open(allow_software, subgroups_setting(setting.as_deref())?)
    }

    /// [`Wgpu::new`], choosing whether kernels with a subgroup variant may take it
    /// (`subgroups`; where the adapter lacks the feature they never do). `false` keeps
    /// every kernel on its plain path, to compare the two.
    pub fn open(allow_software: bool, subgroups: bool) -> Result<Wgpu> {
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()));
        let mut found: Vec<wgpu::Adapter> = adapters
            .into_iter()
            .filter(|a| allow_software || a.get_info().device_type != wgpu::DeviceType::Cpu)
            .collect();
        // Discrete, then integrated, then anything else.
        found.sort_by_key(|a| match a.get_info().device_type {
            wgpu::DeviceType::DiscreteGpu => 0,
            wgpu::DeviceType::IntegratedGpu => 1,
            wgpu::DeviceType::VirtualGpu => 2,
            _ => 3,
        });
        let adapter = found.into_iter().next().ok_or_else(|| {
            Error::NoAdapter(if allow_software {
                "wgpu found no adapter (on Linux, install a Vulkan driver such as mesa-vulkan-drivers)".into()
            } else {
                "wgpu found no hardware adapter".into()
            })
        })?;
        let info = adapter.get_info();
        let limits = adapter.limits();
        let subgroups = subgroups && adapter.features().contains(wgpu::Features::SUBGROUP);
        let features = if subgroups {
            wgpu::Features::SUBGROUP
        } else {
            wgpu::Features::empty()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("godeform"),
            required_features: features,
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .map_err(|e| Error::Gpu(format!("{}: cannot open the device: {e}", info.name)))?;
        let dummy = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("dummy"),
            size: 4,
            usage: wgpu::BufferUsages::STORAGE,
            mapped_at_creation: false,
        });
        let params = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("params"),
            size: (MAX_BATCH * PARAMS_STRIDE) as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Ok(Wgpu {
            device,
            queue,
            info,
            limits,
            pipelines: Mutex::default(),
            pool: Arc::default(),
            dummy,
            params,
            batch: Mutex::default(),
            counters: Counters::default(),
            subgroups,
        })
    }

    /// Whether kernels with a subgroup variant take it (see [`Wgpu::open`]).
    pub fn uses_subgroups(&self) -> bool {
        self.subgroups
    }

    /// The adapter's description.
    pub fn adapter_info(&self) -> &wgpu::AdapterInfo {
        &self.info
    }

    fn pipeline(&self, name: &'static str) -> Result<Arc<wgpu::ComputePipeline>> {
        let mut cache = self
            .pipelines
            .lock()
            .map_err(|_| Error::Gpu("pipeline cache poisoned".into()))?;
        if let Some(p) = cache.get(name) {
            return Ok(p.clone());
        }
        let src = KERNELS
            .iter()
            .find(|(n, _)| *n == name)
            .ok_or_else(|| Error::Gpu(format!("no kernel {name}")))?
            .1;
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = self
            .device
            .create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(name),
                source: wgpu::ShaderSource::Wgsl(format!("{COMMON}\n{src}").into()),
            });
        let pipeline = self
            .device
            .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(name),
                layout: None,
                module: &module,
                entry_point: Some("main"),
                compilation_options: Default::default(),
                cache: None,
            });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(Error::Gpu(format!("kernel {name}: {e}")));
        }
        let pipeline = Arc::new(pipeline);
        cache.insert(name, pipeline.clone());
        Ok(pipeline)
    }

    /// A buffer for `len` f32 values, from the pool when one of its size class is free.
    fn alloc(&self, len: usize) -> Result<GpuBuffer> {
        let bytes = ((len.max(1) * 4) as u64)
            .next_power_of_two()
            .max(MIN_BUFFER_BYTES);
        if bytes > self.limits.max_storage_buffer_binding_size
            || bytes > self.limits.max_buffer_size
        {
            return Err(Error::Gpu(format!(
                "a tensor of {len} values exceeds the adapter's largest storage buffer ({} bytes)",
                self.limits.max_storage_buffer_binding_size
            )));
        }
        let reused = self
            .pool
            .lock()
            .ok()
            .and_then(|mut p| p.free.get_mut(&bytes).and_then(Vec::pop));
        let buffer = reused.unwrap_or_else(|| {
            Counters::bump(&self.counters.storage_buffers);
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: None,
                size: bytes,
                usage: wgpu::BufferUsages::STORAGE
                    | wgpu::BufferUsages::COPY_SRC
                    | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            })
        });
        Ok(GpuBuffer {
            buffer: Some(buffer),
            len,
            pool: Arc::downgrade(&self.pool),
        })
    }

    fn tensor(shape: Vec<usize>, buffer: GpuBuffer) -> Tensor {
        Tensor {
            shape,
            storage: Storage::Gpu(Arc::new(buffer)),
        }
    }

    /// Runs kernel `name` once: `params` as the uniform at binding 0, then `inputs` and
    /// finally `output` at the following bindings, over a grid of `groups` workgroups
    /// (x, y, z), folding x into y beyond the adapter's per-dimension limit.
    fn dispatch(
        &self,
        name: &'static str,
        params: &[u32],
        inputs: &[&wgpu::Buffer],
        output: &GpuBuffer,
        groups: [u32; 3],
    ) -> Result<()> {
        let pipeline = self.pipeline(name)?;
        let bytes: &[u8] = bytemuck::cast_slice(params);
        if bytes.is_empty() || bytes.len() > PARAMS_STRIDE {
            return Err(Error::Gpu(format!(
                "kernel {name}: {} bytes of parameters (1 to {PARAMS_STRIDE} fit)",
                bytes.len()
            )));
        }
        let max = self.limits.max_compute_workgroups_per_dimension.max(1);
        let [x, y, z] = groups;
        let (x, y) = if x > max {
            (max, y * x.div_ceil(max))
        } else {
            (x, y)
        };
        if y > max || z > max {
            return Err(Error::Gpu(format!(
                "{name}: a grid of {groups:?} workgroups exceeds the adapter's limit {max}"
            )));
        }
        let out = output.raw()?;
        let mut batch = self.batch()?;
        let offset = batch.params.len();
        batch.params.extend_from_slice(bytes);
        batch.params.resize(offset + PARAMS_STRIDE, 0);
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let mut entries = vec![wgpu::BindGroupEntry {
            binding: 0,
            resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                buffer: &self.params,
                offset: offset as u64,
                size: std::num::NonZeroU64::new(bytes.len() as u64),
            }),
        }];
        for (i, b) in inputs.iter().chain(std::iter::once(&out)).enumerate() {
            entries.push(wgpu::BindGroupEntry {
                binding: i as u32 + 1,
                resource: b.as_entire_binding(),
            });
        }
        let bind_group = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(name),
            layout: &pipeline.get_bind_group_layout(0),
            entries: &entries,
        });
        if let Some(e) = pollster::block_on(scope.pop()) {
            batch.params.truncate(offset);
            return Err(Error::Gpu(format!("kernel {name}: {e}")));
        }
        {
            let encoder = self.encoder(&mut batch);
            let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some(name),
                timestamp_writes: None,
            });
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bind_group, &[]);
            if x > 0 && y > 0 && z > 0 {
                pass.dispatch_workgroups(x, y, z);
            }
        }
        batch.kernels.push(name);
        Counters::bump(&self.counters.dispatches);
        if batch.kernels.len() >= MAX_BATCH {
            self.submit(&mut batch)?;
        }
        Ok(())
    }

    fn batch(&self) -> Result<MutexGuard<'_, Batch>> {
        self.batch
            .lock()
            .map_err(|_| Error::Gpu("command batch poisoned".into()))
    }

    /// The batch's encoder, opened if it has none.
    fn encoder<'a>(&self, batch: &'a mut Batch) -> &'a mut wgpu::CommandEncoder {
        batch.encoder.get_or_insert_with(|| {
            self.device
                .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                    label: Some("batch"),
                })
        })
    }

    /// Submits what the batch holds (nothing when it is empty); an error names the
    /// kernels it held.
    fn submit(&self, batch: &mut Batch) -> Result<()> {
        let Some(encoder) = batch.encoder.take() else {
            return Ok(());
        };
        let kernels = std::mem::take(&mut batch.kernels);
        let params = std::mem::take(&mut batch.params);
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        if !params.is_empty() {
            self.queue.write_buffer(&self.params, 0, &params);
        }
        self.queue.submit([encoder.finish()]);
        Counters::bump(&self.counters.submissions);
        match pollster::block_on(scope.pop()) {
            Some(e) => {
                let mut names = kernels.clone();
                names.dedup();
                Err(Error::Gpu(format!(
                    "a batch of {} dispatches ({}): {e}",
                    kernels.len(),
                    names.join(", ")
                )))
            }
            None => Ok(()),
        }
    }

    /// Submits the recorded dispatches.
    fn flush(&self) -> Result<()> {
        self.submit(&mut *self.batch()?)
    }

    /// The buffer of an optional input, or the dummy buffer where it is absent.
    fn optional<'a>(&'a self, t: Option<&'a Tensor>, op: &'static str) -> Result<&'a wgpu::Buffer> {
        match t {
            Some(t) => t.gpu(op)?.raw(),
            None => Ok(&self.dummy),
        }
    }

    /// A storage buffer holding `values` (index tables and offsets, stored as f32).
    fn table(&self, values: &[f32]) -> wgpu::Buffer {
        Counters::bump(&self.counters.tables);
        self.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("table"),
                contents: bytemuck::cast_slice(if values.is_empty() { &[0f32] } else { values }),
                usage: wgpu::BufferUsages::STORAGE,
            })
    }

    /// Downloads a tensor of indices stored as f32.
    fn download_indices(&self, t: &Tensor) -> Result<Vec<u32>> {
        Ok(self.download(t)?.into_iter().map(|v| v as u32).collect())
    }
}

impl Backend for Wgpu {
    fn name(&self) -> String {
        let kind = if self.is_software() {
            "software adapter"
        } else {
            "GPU"
        };
        let subgroups = if self.subgroups { ", subgroups" } else { "" };
        format!(
            "{} ({kind}, {:?}{subgroups})",
            self.info.name, self.info.backend
        )
    }

    fn is_software(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }

    fn gpu_counts(&self) -> Option<GpuCounts> {
        let read = |c: &AtomicU64| c.load(Ordering::Relaxed);
        let c = &self.counters;
        Some(GpuCounts {
            dispatches: read(&c.dispatches),
            submissions: read(&c.submissions),
            storage_buffers: read(&c.storage_buffers),
            tables: read(&c.tables),
            readbacks: read(&c.readbacks),
        })
    }

    fn synchronize(&self) -> Result<()> {
        self.flush()?;
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| Error::Gpu(e.to_string()))
    }

    fn upload(&self, data: &[f32], shape: &[usize]) -> Result<Tensor> {
        check_len("upload", shape, data.len())?;
        let buffer = self.alloc(data.len())?;
        if !data.is_empty() {
            // A write lands before the next submission's commands: the recorded ones go
            // first, since the buffer may be a pooled one they still use.
            self.flush()?;
            self.queue
                .write_buffer(buffer.raw()?, 0, bytemuck::cast_slice(data));
        }
        Ok(Self::tensor(shape.to_vec(), buffer))
    }

    fn download(&self, t: &Tensor) -> Result<Vec<f32>> {
        let src = t.gpu("download")?;
        let bytes = (src.len * 4) as u64;
        if bytes == 0 {
            return Ok(Vec::new());
        }
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("download"),
            size: bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        {
            let mut batch = self.batch()?;
            self.encoder(&mut batch)
                .copy_buffer_to_buffer(src.raw()?, 0, &staging, 0, bytes);
            self.submit(&mut batch)?;
        }
        Counters::bump(&self.counters.readbacks);
        let (tx, rx) = std::sync::mpsc::channel();
        staging.map_async(wgpu::MapMode::Read, .., move |r| {
            let _ = tx.send(r);
        });
        self.synchronize()?;
        rx.recv()
            .map_err(|e| Error::Gpu(format!("download: {e}")))?
            .map_err(|e| Error::Gpu(format!("download: {e}")))?;
        let view = staging
            .get_mapped_range(..)
            .map_err(|e| Error::Gpu(format!("download: {e}")))?;
        let values = bytemuck::cast_slice(&view).to_vec();
        drop(view);
        staging.unmap();
        Ok(values)
    }

    fn matmul(
        &self,
        a: &Tensor,
        b: &Tensor,
        bias: Option<&Tensor>,
        spec: Matmul,
    ) -> Result<Tensor> {
        matmul::matmul(self, a, b, bias, spec)
    }

    fn layer_norm(&self, x: &Tensor, gamma: &Tensor, beta: &Tensor, eps: f32) -> Result<Tensor> {
        rows::layer_norm(self, x, gamma, beta, eps)
    }

    fn activation(&self, x: &Tensor, activation: Activation) -> Result<Tensor> {
        elementwise::activation(self, x, activation)
    }

    fn add(&self, a: &Tensor, b: &Tensor) -> Result<Tensor> {
        elementwise::add(self, a, b)
    }

    fn scale(&self, x: &Tensor, s: f32) -> Result<Tensor> {
        elementwise::scale(self, x, s)
    }

    fn softmax(&self, x: &Tensor) -> Result<Tensor> {
        rows::softmax(self, x)
    }

    fn concat(&self, parts: &[&Tensor]) -> Result<Tensor> {
        copy::concat(self, parts)
    }

    fn gather_rows(&self, x: &Tensor, indices: &[u32]) -> Result<Tensor> {
        copy::gather_rows(self, x, indices)
    }

    fn l2_normalize(&self, x: &Tensor) -> Result<Tensor> {
        rows::l2_normalize(self, x)
    }

    fn attention(
        &self,
        q: &Tensor,
        k: &Tensor,
        v: &Tensor,
        mask: Option<&Tensor>,
        spec: Attention,
    ) -> Result<Tensor> {
        attention::attention(self, q, k, v, mask, spec)
    }

    fn rope(
        &self,
        x: &Tensor,
        cos: &Tensor,
        sin: &Tensor,
        heads: usize,
        first: usize,
    ) -> Result<Tensor> {
        rope::rope(self, x, cos, sin, heads, first)
    }

    fn bilinear(&self, grid: &Tensor, points: &Tensor) -> Result<Tensor> {
        bilinear::bilinear(self, grid, points)
    }

    fn patchify(&self, images: &Tensor, patch: usize) -> Result<Tensor> {
        patchify::patchify(self, images, patch)
    }

    fn knn(&self, points: &Tensor, queries: &Tensor, k: usize) -> Result<(Vec<u32>, Tensor)> {
        knn::knn(self, points, queries, k)
    }

    fn farthest_point_sampling(
        &self,
        points: &Tensor,
        count: usize,
        start: usize,
    ) -> Result<Vec<u32>> {
        fps::farthest_point_sampling(self, points, count, start)
    }

    fn sparse_conv(
        &self,
        x: &Tensor,
        nb: &NeighborTable,
        weight: &Tensor,
        bias: Option<&Tensor>,
    ) -> Result<Tensor> {
        sparse_conv::sparse_conv(self, x, nb, weight, bias)
    }

    /// The sparse convolution over the image grid's neighbour table (padding: no
    /// neighbour), then the activation.
    fn conv2d(
        &self,
        x: &Tensor,
        weight: &Tensor,
        bias: Option<&Tensor>,
        spec: crate::ops::Conv2d,
    ) -> Result<Tensor> {
        let (k, ..) = spec.dims(x, weight, bias)?;
        let table = crate::sparse::grid_table(spec.height, spec.width, k, spec.dilation);
        let out = sparse_conv::sparse_conv(self, x, &table, weight, bias)?;
        match spec.activation {
            crate::ops::Activation::None => Ok(out),
            a => self.activation(&out, a),
        }
    }

    fn segment_reduce(&self, x: &Tensor, offsets: &[u32], op: Segment) -> Result<Tensor> {
        segment::segment_reduce(self, x, offsets, op)
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_subgroup_setting_takes_0_or_1_and_names_anything_else() {
        assert!(matches!(super::subgroups_setting(None), Ok(true)));
        assert!(matches!(super::subgroups_setting(Some("1")), Ok(true)));
        assert!(matches!(super::subgroups_setting(Some("0")), Ok(false)));
        let e = super::subgroups_setting(Some("off"))
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            e.contains("GODEFORM_GPU_SUBGROUPS=\"off\"") && e.contains("expected 0"),
            "{e}"
        );
    }
}
