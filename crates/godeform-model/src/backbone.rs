//! The deformation backbone (docs/MODEL.md step 9) as in `godeform.model.backbone`: a
//! PointTransformerV3-style U-Net with fixed serialization orders. The index work
//! (grids, voxels, space-filling-curve codes, patches) is done on the host; the
//! features stay on the backend.

use std::collections::HashMap;

use crate::config::BackboneConfig;
use crate::error::{Error, Result};
use crate::layers::{Block, Linear, Loader, Mlp, Norm, Projection};
use godeform_gpu::ops::{Activation, Backend, Segment};
use godeform_gpu::sparse::{NeighborTable, neighbor_table};
use godeform_gpu::tensor::Tensor;

/// `sum_i (x_i << 3i + 2) | (y_i << 3i + 1) | (z_i << 3i)` over bits `i < depth`.
fn interleave(x: i64, y: i64, z: i64, depth: u32) -> i64 {
    (0..depth).fold(0, |code, i| {
        code | ((x >> i) & 1) << (3 * i + 2)
            | ((y >> i) & 1) << (3 * i + 1)
            | ((z >> i) & 1) << (3 * i)
    })
}

/// Skilling's transposed Hilbert index of `p` on a `2^depth` cube, interleaved.
fn hilbert(p: [i64; 3], depth: u32) -> i64 {
    let mut x = p;
    let mut q = 1i64 << (depth - 1);
    while q > 1 {
        let mask = q - 1;
        for i in 0..3 {
            if x[i] & q != 0 {
                x[0] ^= mask;
            } else {
                let t = (x[0] ^ x[i]) & mask;
                x[0] ^= t;
                x[i] ^= t;
            }
        }
        q >>= 1;
    }
    x[1] ^= x[0];
    x[2] ^= x[1];
    let mut t = 0;
    let mut q = 1i64 << (depth - 1);
    while q > 1 {
        if x[2] & q != 0 {
            t ^= q - 1;
        }
        q >>= 1;
    }
    interleave(x[0] ^ t, x[1] ^ t, x[2] ^ t, depth)
}

/// The code of grid cell `g` (x, y, z) in one of the four orders.
pub fn serialize(g: [i64; 3], order: &str, depth: u32) -> i64 {
    let (g, base) = match order.strip_suffix("-trans") {
        Some(base) => ([g[1], g[0], g[2]], base),
        None => (g, order),
    };
    if base == "hilbert" {
        hilbert(g, depth)
    } else {
        interleave(g[0], g[1], g[2], depth)
    }
}

/// Serialized patches of a level: flat slot rows, key mask and each row's slot.
struct Patches {
    index: Vec<u32>,
    mask: Tensor,
    back: Vec<u32>,
    count: usize,
}

/// The distinct (cloud, cell) voxels of some rows, in ascending key order.
struct Voxels {
    /// Each row's voxel.
    inverse: Vec<u32>,
    /// Rows sorted by voxel (stable) and the voxel offsets into that order, for
    /// segment reductions over each voxel's rows.
    by_voxel: Vec<u32>,
    offsets: Vec<u32>,
    /// Voxel cells and clouds (those of each voxel's first row).
    grid: Vec<[i64; 3]>,
    batch: Vec<u32>,
}

/// The voxels of rows `grid` (cells) and `batch` (clouds), cells in `[0, 2^depth)`.
fn voxelize(grid: &[[i64; 3]], batch: &[u32], depth: u32) -> Result<Voxels> {
    let limit = 1i64 << depth;
    if let Some(g) = grid.iter().find(|g| g.iter().any(|&v| v < 0 || v >= limit)) {
        return Err(Error::input(
            "backbone",
            format!(
                "grid cell {g:?} outside [0, 2^{depth}): the points span more than {limit} grid cells; raise backbone.grid_size"
            ),
        ));
    }
    let keys: Vec<i64> = grid
        .iter()
        .zip(batch)
        .map(|(g, &b)| key(*g, b, depth))
        .collect();
    let mut distinct = keys.clone();
    distinct.sort_unstable();
    distinct.dedup();
    let position: HashMap<i64, u32> = distinct
        .iter()
        .enumerate()
        .map(|(i, &k)| (k, i as u32))
        .collect();
    let inverse: Vec<u32> = keys.iter().map(|k| position[k]).collect();
    let mut by_voxel: Vec<u32> = (0..grid.len() as u32).collect();
    by_voxel.sort_by_key(|&r| inverse[r as usize]);
    let mut offsets = vec![0u32; distinct.len() + 1];
    for &v in &inverse {
        offsets[v as usize + 1] += 1;
    }
    for i in 0..distinct.len() {
        offsets[i + 1] += offsets[i];
    }
    let first_rows: Vec<u32> = offsets[..distinct.len()]
        .iter()
        .map(|&o| by_voxel[o as usize])
        .collect();
    Ok(Voxels {
        grid: first_rows.iter().map(|&r| grid[r as usize]).collect(),
        batch: first_rows.iter().map(|&r| batch[r as usize]).collect(),
        inverse,
        by_voxel,
        offsets,
    })
}

/// One resolution of the point set: rows with grid cells and clouds, their voxels and
/// the voxels' neighbour table.
struct Level {
    grid: Vec<[i64; 3]>,
    batch: Vec<u32>,
    clouds: usize,
    voxels: Voxels,
    table: NeighborTable,
}

fn key(g: [i64; 3], batch: u32, depth: u32) -> i64 {
    i64::from(batch) << (3 * depth) | g[2] << (2 * depth) | g[1] << depth | g[0]
}

impl Level {
    fn new(
        grid: Vec<[i64; 3]>,
        batch: Vec<u32>,
        clouds: usize,
        c: &BackboneConfig,
    ) -> Result<Level> {
        let voxels = voxelize(&grid, &batch, c.serialization_depth)?;
        // Clouds are kept apart in the neighbour table by a gap of 2^depth + 2 along z.
        let gap = (1i64 << c.serialization_depth) + 2;
        let coords: Vec<[i32; 3]> = voxels
            .grid
            .iter()
            .zip(&voxels.batch)
            .map(|(g, &b)| [g[0] as i32, g[1] as i32, (g[2] + i64::from(b) * gap) as i32])
            .collect();
        let table = neighbor_table(&coords, c.cpe_kernel)?;
        Ok(Level {
            grid,
            batch,
            clouds,
            voxels,
            table,
        })
    }

    fn len(&self) -> usize {
        self.grid.len()
    }

    /// The next coarser level (its rows are this level's `grid / stride` cells) and the
    /// parent cells of this level's rows (for pooling and unpooling).
    fn pooled(&self, c: &BackboneConfig) -> Result<(Level, Voxels)> {
        let coarse: Vec<[i64; 3]> = self
            .grid
            .iter()
            .map(|g| g.map(|v| v.div_euclid(c.pool_stride)))
            .collect();
        let parents = voxelize(&coarse, &self.batch, c.serialization_depth)?;
        let level = Level::new(parents.grid.clone(), parents.batch.clone(), self.clouds, c)?;
        Ok((level, parents))
    }

    fn patches(&self, b: &dyn Backend, order: &str, size: usize, depth: u32) -> Result<Patches> {
        let keys: Vec<i64> = self
            .grid
            .iter()
            .zip(&self.batch)
            .map(|(g, &bt)| i64::from(bt) << (3 * depth) | serialize(*g, order, depth))
            .collect();
        let mut perm: Vec<u32> = (0..self.len() as u32).collect();
        perm.sort_by_key(|&r| keys[r as usize]);
        let mut counts = vec![0usize; self.clouds];
        for &bt in &self.batch {
            counts[bt as usize] += 1;
        }
        let per_cloud: Vec<usize> = counts.iter().map(|n| n.div_ceil(size)).collect();
        let total: usize = per_cloud.iter().sum();
        let (mut index, mut mask) = (vec![0u32; total * size], vec![0f32; total * size]);
        let mut back = vec![0u32; self.len()];
        let (mut first_patch, mut start) = (0, 0);
        for (cloud, &n) in counts.iter().enumerate() {
            for local in 0..n {
                let row = perm[start + local];
                let slot = (first_patch + local / size) * size + local % size;
                index[slot] = row;
                mask[slot] = 1.0;
                back[row as usize] = slot as u32;
            }
            first_patch += per_cloud[cloud];
            start += n;
        }
        Ok(Patches {
            index,
            mask: b.upload(&mask, &[total, size])?,
            back,
            count: total,
        })
    }
}

/// `x += cpe(x)`, then a transformer block inside serialized patches.
struct SerializedBlock {
    conv_weight: Tensor,
    conv_bias: Tensor,
    proj: Linear,
    norm: Norm,
    layer: Block,
}

impl SerializedBlock {
    fn load(
        l: &mut Loader<'_>,
        p: &str,
        dim: usize,
        heads: usize,
        c: &BackboneConfig,
        eps: f64,
    ) -> Result<SerializedBlock> {
        let taps = c.cpe_kernel.pow(3);
        Ok(SerializedBlock {
            conv_weight: l.tensor(&format!("{p}.cpe.conv.weight"), &[taps, dim, dim])?,
            conv_bias: l.tensor(&format!("{p}.cpe.conv.bias"), &[dim])?,
            proj: l.linear(&format!("{p}.cpe.proj"), dim, dim)?,
            norm: l.norm(&format!("{p}.cpe.norm"), dim, eps)?,
            layer: l.block(&format!("{p}.layer"), dim, heads, c.mlp_ratio, eps, None)?,
        })
    }

    fn apply(
        &self,
        b: &dyn Backend,
        x: &Tensor,
        level: &Level,
        patches: &Patches,
    ) -> Result<Tensor> {
        let dim = *x.shape().last().unwrap_or(&0);
        let v = &level.voxels;
        let sorted = b.gather_rows(x, &v.by_voxel)?;
        let per_voxel = b.segment_reduce(&sorted, &v.offsets, Segment::Mean)?;
        let conv = b.sparse_conv(
            &per_voxel,
            &level.table,
            &self.conv_weight,
            Some(&self.conv_bias),
        )?;
        let cpe = self.norm.apply(
            b,
            &self
                .proj
                .apply(b, &b.gather_rows(&conv, &v.inverse)?, Activation::None)?,
        )?;
        let x = b.add(x, &cpe)?;
        let size = patches.index.len() / patches.count;
        let grouped = b
            .gather_rows(&x, &patches.index)?
            .reshape(&[patches.count, size, dim])?;
        let out = self.layer.apply(b, &grouped, None, Some(&patches.mask))?;
        Ok(b.gather_rows(&out.reshape(&[patches.count * size, dim])?, &patches.back)?)
    }
}

struct Stage {
    blocks: Vec<SerializedBlock>,
    patch: usize,
    /// Encoder stages after the first: `pool.proj`, `pool.norm`.
    pool: Option<(Linear, Norm)>,
    /// Decoder stages: `unpool.parent`, `unpool.skip`.
    unpool: Option<(Projection, Projection)>,
}

/// The backbone's weights.
pub struct Backbone {
    config: BackboneConfig,
    stem: Projection,
    enc: Vec<Stage>,
    dec: Vec<Stage>,
    head: Mlp,
}

impl Backbone {
    /// Loads `backbone.*` for per-point inputs of width `in_dim`.
    pub fn load(
        l: &mut Loader<'_>,
        c: &BackboneConfig,
        in_dim: usize,
        eps: f64,
    ) -> Result<Backbone> {
        let stage = |l: &mut Loader<'_>,
                     p: &str,
                     dim: usize,
                     depth: usize,
                     heads: usize,
                     patch: usize|
         -> Result<Stage> {
            Ok(Stage {
                blocks: (0..depth)
                    .map(|i| {
                        SerializedBlock::load(l, &format!("{p}.blocks.{i}"), dim, heads, c, eps)
                    })
                    .collect::<Result<_>>()?,
                patch,
                pool: None,
                unpool: None,
            })
        };
        let mut enc = Vec::new();
        for (s, &dim) in c.enc_channels.iter().enumerate() {
            let p = format!("backbone.enc.{s}");
            let mut st = stage(
                l,
                &p,
                dim,
                c.enc_depths[s],
                c.enc_heads[s],
                c.enc_patch_size[s],
            )?;
            if s > 0 {
                let prev = c.enc_channels[s - 1];
                st.pool = Some((
                    l.linear(&format!("{p}.pool.proj"), prev, dim)?,
                    l.norm(&format!("{p}.pool.norm"), dim, eps)?,
                ));
            }
            enc.push(st);
        }
        let mut dec = Vec::new();
        for (s, &dim) in c.dec_channels.iter().enumerate() {
            let p = format!("backbone.dec.{s}");
            let above = c
                .dec_channels
                .get(s + 1)
                .copied()
                .unwrap_or(c.enc_channels[c.enc_channels.len() - 1]);
            let mut st = stage(
                l,
                &p,
                dim,
                c.dec_depths[s],
                c.dec_heads[s],
                c.dec_patch_size[s],
            )?;
            st.unpool = Some((
                Projection::load(l, &format!("{p}.unpool.parent"), above, dim, eps)?,
                Projection::load(l, &format!("{p}.unpool.skip"), c.enc_channels[s], dim, eps)?,
            ));
            dec.push(st);
        }
        let last = c.dec_channels.first().copied().unwrap_or(c.enc_channels[0]);
        Ok(Backbone {
            stem: Projection::load(l, "backbone.stem", in_dim, c.enc_channels[0], eps)?,
            head: l.mlp("backbone.head", last, c.head_hidden, 3)?,
            enc,
            dec,
            config: c.clone(),
        })
    }

    fn run_stage(
        &self,
        b: &dyn Backend,
        stage: &Stage,
        mut h: Tensor,
        level: &Level,
    ) -> Result<Tensor> {
        let orders = &self.config.orders;
        let mut cache: HashMap<&str, Patches> = HashMap::new();
        for (i, block) in stage.blocks.iter().enumerate() {
            let order = orders[i % orders.len()].as_str();
            if !cache.contains_key(order) {
                cache.insert(
                    order,
                    level.patches(b, order, stage.patch, self.config.serialization_depth)?,
                );
            }
            h = block.apply(b, &h, level, &cache[order])?;
        }
        Ok(h)
    }

    /// Velocities `[B, N, 3]` for points `x` (host, `B x N x 3` flat) with per-point
    /// inputs `features` `[B, N, in_dim]`.
    pub fn forward(
        &self,
        b: &dyn Backend,
        x: &[f32],
        clouds: usize,
        features: &Tensor,
    ) -> Result<Tensor> {
        let c = &self.config;
        let n = x.len() / 3 / clouds.max(1);
        // Stage-0 cells: floor((x - min over the cloud) / grid), per axis, in f32.
        let mut grid = Vec::with_capacity(clouds * n);
        for cloud in x.chunks_exact(3 * n.max(1)) {
            let mut lo = [f32::INFINITY; 3];
            for p in cloud.chunks_exact(3) {
                for a in 0..3 {
                    lo[a] = lo[a].min(p[a]);
                }
            }
            for p in cloud.chunks_exact(3) {
                grid.push([0, 1, 2].map(|a| ((p[a] - lo[a]) / c.grid_size as f32).floor() as i64));
            }
        }
        let batch: Vec<u32> = (0..clouds * n).map(|r| (r / n.max(1)) as u32).collect();
        let mut levels = vec![Level::new(grid, batch, clouds, c)?];
        let mut parents = Vec::new();
        for _ in 1..self.enc.len() {
            let (level, up) = levels[levels.len() - 1].pooled(c)?;
            levels.push(level);
            parents.push(up);
        }
        let mut h = self.stem.apply(
            b,
            &features.reshape(&[clouds * n, features.len() / (clouds * n).max(1)])?,
        )?;
        let mut skips = Vec::new();
        for (s, stage) in self.enc.iter().enumerate() {
            if let Some((proj, norm)) = &stage.pool {
                // Max of proj(x) over each parent cell: rows grouped by parent first.
                let up = &parents[s - 1];
                let projected =
                    b.gather_rows(&proj.apply(b, &h, Activation::None)?, &up.by_voxel)?;
                let pooled =
                    norm.apply(b, &b.segment_reduce(&projected, &up.offsets, Segment::Max)?)?;
                h = b.activation(&pooled, Activation::Gelu)?;
            }
            h = self.run_stage(b, stage, h, &levels[s])?;
            skips.push(h.clone());
        }
        for s in (0..self.dec.len()).rev() {
            let stage = &self.dec[s];
            if let Some((parent, skip)) = &stage.unpool {
                let up = b.gather_rows(&parent.apply(b, &h)?, &parents[s].inverse)?;
                h = b.add(&skip.apply(b, &skips[s])?, &up)?;
            }
            h = self.run_stage(b, stage, h, &levels[s])?;
        }
        Ok(self.head.apply(b, &h)?.reshape(&[clouds, n, 3])?)
    }
}
