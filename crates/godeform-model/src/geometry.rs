//! The geometric encoder (docs/MODEL.md step 6, Point-MAE style) as in
//! `godeform.model.geometry`: FPS centres, k-NN groups, mini-PointNet tokens, a
//! transformer with the positional embedding re-added before every block, and an
//! inverse-distance decoder back to every point; and the geometry-guided propagation
//! of visible features to every point by those features' affinity ([`propagate`]).

use godeform_core::Vec3;

use crate::config::GeometryConfig;
use crate::error::Result;
use crate::layers::{Block, Linear, Loader, Mlp, Norm};
use godeform_gpu::ops::{Activation, Attention, Backend, Matmul, Segment};
use godeform_gpu::tensor::Tensor;

/// Geometry-guided propagation (the paper's Eq. for F_complete): for every point j of
/// `g_all` `[B, N, C]`, `out_j = sum_i softmax_i(cos(g_j, g_i) / tau) f_i` over the
/// visible points i of `g_vis` `[B, M, C]` with features `f_vis` `[B, M, D]`, padded
/// points excluded by `mask` `[B, M]`. One-head attention of the L2-normalised
/// geometry features at scale `1 / tau`: the backend's fused kernel never stores the
/// N x M affinities.
pub fn propagate(
    b: &dyn Backend,
    g_all: &Tensor,
    g_vis: &Tensor,
    f_vis: &Tensor,
    mask: Option<&Tensor>,
    tau: f32,
) -> godeform_gpu::Result<Tensor> {
    if !(tau > 0.0 && tau.is_finite()) {
        return Err(godeform_gpu::Error::Shape {
            op: "propagate",
            reason: format!("tau must be positive, got {tau}"),
        });
    }
    let (q, k) = (b.l2_normalize(g_all)?, b.l2_normalize(g_vis)?);
    b.attention(
        &q,
        &k,
        f_vis,
        mask,
        Attention {
            heads: 1,
            scale: Some(1.0 / tau),
        },
    )
}

/// The mini-PointNet of a group: `fc2(relu(fc1 p))`, `[group max, h]`, `fc4(relu(fc3 .))`,
/// group max.
struct PointNet {
    fc: [Linear; 4],
}

/// The encoder's weights.
pub struct GeometryEncoder {
    config: GeometryConfig,
    group_embed: PointNet,
    pos_embed: Mlp,
    layers: Vec<Block>,
    norm: Norm,
    decoder: Mlp,
}

/// Rows of `x` viewed as `rows x cols` at `indices`, in the batch-major flat layout.
fn flat_gather(b: &dyn Backend, x: &Tensor, indices: &[u32], shape: &[usize]) -> Result<Tensor> {
    let cols = *x.shape().last().unwrap_or(&0);
    let rows = x.len() / cols.max(1);
    Ok(b.gather_rows(&x.reshape(&[rows, cols])?, indices)?
        .reshape(shape)?)
}

impl GeometryEncoder {
    /// Loads `geometry.*`.
    pub fn load(l: &mut Loader<'_>, c: &GeometryConfig, eps: f64) -> Result<GeometryEncoder> {
        let (w0, w1, w2) = (
            c.pointnet_widths[0],
            c.pointnet_widths[1],
            c.pointnet_widths[2],
        );
        let p = "geometry.group_embed";
        Ok(GeometryEncoder {
            group_embed: PointNet {
                fc: [
                    l.linear(&format!("{p}.fc1"), 3, w0)?,
                    l.linear(&format!("{p}.fc2"), w0, w1)?,
                    l.linear(&format!("{p}.fc3"), 2 * w1, w2)?,
                    l.linear(&format!("{p}.fc4"), w2, c.width)?,
                ],
            },
            pos_embed: l.mlp("geometry.pos_embed", 3, c.pos_hidden, c.width)?,
            layers: (0..c.depth)
                .map(|i| {
                    l.block(
                        &format!("geometry.layers.{i}"),
                        c.width,
                        c.heads,
                        c.mlp_ratio,
                        eps,
                        None,
                    )
                })
                .collect::<Result<_>>()?,
            norm: l.norm("geometry.norm", c.width, eps)?,
            decoder: l.mlp("geometry.decoder", c.width + 3, c.width, c.out_dim)?,
            config: c.clone(),
        })
    }

    /// Per-point features G `[B, N, out_dim]` of template clouds `points` (host, B x N).
    pub fn forward(&self, b: &dyn Backend, clouds: &[Vec<Vec3>]) -> Result<Tensor> {
        let c = &self.config;
        let (batch, n) = (clouds.len(), clouds.first().map_or(0, Vec::len));
        let (g, s) = (c.num_groups, c.group_size);
        let mut centres = Vec::with_capacity(batch * g * 3);
        let mut groups = Vec::with_capacity(batch * g * s * 3);
        let mut flat_points = Vec::with_capacity(batch * n * 3);
        let mut near_rows = Vec::with_capacity(batch * n * c.interp_k);
        let mut weights = Vec::with_capacity(batch * n * c.interp_k);
        for (i, cloud) in clouds.iter().enumerate() {
            let chosen = godeform_core::geometry::sampling::farthest_point_sampling(cloud, g, 0)?;
            let cs: Vec<Vec3> = chosen.iter().map(|&j| cloud[j as usize]).collect();
            let found = godeform_core::geometry::neighbors::knn(cloud, &cs, s)?;
            for (k, centre) in cs.iter().enumerate() {
                centres.extend_from_slice(&centre.to_array());
                for &j in &found.indices[k * s..(k + 1) * s] {
                    groups.extend_from_slice(&(cloud[j as usize] - *centre).to_array());
                }
            }
            let near = godeform_core::geometry::neighbors::knn(&cs, cloud, c.interp_k)?;
            for (row, d2) in near
                .indices
                .chunks_exact(c.interp_k)
                .zip(near.sq_dists.chunks_exact(c.interp_k))
            {
                let w: Vec<f32> = d2.iter().map(|d| 1.0 / (d + c.interp_eps as f32)).collect();
                let total: f32 = w.iter().sum();
                weights.extend(w.iter().map(|x| x / total));
                near_rows.extend(row.iter().map(|&j| (i * g) as u32 + j));
            }
            flat_points.extend(cloud.iter().flat_map(|p| p.to_array()));
        }
        // Tokens: the mini-PointNet over each group.
        let fc = &self.group_embed.fc;
        let p = b.upload(&groups, &[batch * g * s, 3])?;
        let h = fc[0].apply(b, &p, Activation::Relu)?;
        let h = fc[1].apply(b, &h, Activation::None)?;
        let offsets: Vec<u32> = (0..=batch * g).map(|k| (k * s) as u32).collect();
        let pooled = b.segment_reduce(&h, &offsets, Segment::Max)?;
        let owner: Vec<u32> = (0..batch * g * s).map(|r| (r / s) as u32).collect();
        let h = b.concat(&[&b.gather_rows(&pooled, &owner)?, &h])?;
        let h = fc[2].apply(b, &h, Activation::Relu)?;
        let h = fc[3].apply(b, &h, Activation::None)?;
        let mut x = b
            .segment_reduce(&h, &offsets, Segment::Max)?
            .reshape(&[batch, g, c.width])?;
        let pos = self
            .pos_embed
            .apply(b, &b.upload(&centres, &[batch, g, 3])?)?;
        for layer in &self.layers {
            x = layer.apply(b, &b.add(&x, &pos)?, None, None)?;
        }
        let x = self.norm.apply(b, &x)?;
        // Decoder: inverse-distance weights of the nearest centres, a (1 x k)(k x width)
        // product per point, then [interp, xyz] through the MLP.
        let k = c.interp_k;
        let gathered = flat_gather(b, &x, &near_rows, &[batch * n, k, c.width])?;
        let w = b.upload(&weights, &[batch * n, 1, k])?;
        let interp = b
            .matmul(&w, &gathered, None, Matmul::default())?
            .reshape(&[batch, n, c.width])?;
        let xyz = b.upload(&flat_points, &[batch, n, 3])?;
        self.decoder.apply(b, &b.concat(&[&interp, &xyz])?)
    }
}
