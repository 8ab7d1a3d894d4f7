//! The layers the network is built of, as in `godeform.model.transformer`: linear
//! layers with PyTorch's `[out, in]` weights, layer norms, the GELU MLP and the
//! pre-norm transformer block with optional cross-attention and key mask.

use crate::error::Result;
use crate::weights::Weights;
use godeform_gpu::ops::{Activation, Attention, Backend, Matmul};
use godeform_gpu::tensor::Tensor;

/// Uploads weights by key onto a backend.
pub struct Loader<'a> {
    /// The weights file.
    pub weights: &'a mut Weights,
    /// Where the tensors go.
    pub backend: &'a dyn Backend,
}

impl Loader<'_> {
    /// The tensor `key` of exactly `shape`, uploaded.
    pub fn tensor(&mut self, key: &str, shape: &[usize]) -> Result<Tensor> {
        let values = self.weights.take(key, shape)?;
        Ok(self.backend.upload(&values, shape)?)
    }

    /// `prefix.weight` `[out, in]` and `prefix.bias` `[out]`.
    pub fn linear(&mut self, prefix: &str, inp: usize, out: usize) -> Result<Linear> {
        Ok(Linear {
            weight: self.tensor(&format!("{prefix}.weight"), &[out, inp])?,
            bias: Some(self.tensor(&format!("{prefix}.bias"), &[out])?),
        })
    }

    /// `prefix.weight` and `prefix.bias`, both `[dim]`.
    pub fn norm(&mut self, prefix: &str, dim: usize, eps: f64) -> Result<Norm> {
        Ok(Norm {
            gamma: self.tensor(&format!("{prefix}.weight"), &[dim])?,
            beta: self.tensor(&format!("{prefix}.bias"), &[dim])?,
            eps: eps as f32,
        })
    }

    /// `prefix.fc1` (`inp -> hidden`) and `prefix.fc2` (`hidden -> out`).
    pub fn mlp(&mut self, prefix: &str, inp: usize, hidden: usize, out: usize) -> Result<Mlp> {
        Ok(Mlp {
            fc1: self.linear(&format!("{prefix}.fc1"), inp, hidden)?,
            fc2: self.linear(&format!("{prefix}.fc2"), hidden, out)?,
        })
    }

    /// A pre-norm block of width `dim`; `context` is the width of a cross-attention's
    /// keys and values (with its own `norm_context`), `None` for self-attention.
    pub fn block(
        &mut self,
        prefix: &str,
        dim: usize,
        heads: usize,
        mlp_ratio: usize,
        eps: f64,
        context: Option<usize>,
    ) -> Result<Block> {
        let kv = context.unwrap_or(dim);
        let a = format!("{prefix}.attention");
        Ok(Block {
            norm1: self.norm(&format!("{prefix}.norm1"), dim, eps)?,
            norm_context: context
                .map(|c| self.norm(&format!("{prefix}.norm_context"), c, eps))
                .transpose()?,
            q: self.linear(&format!("{a}.q_proj"), dim, dim)?,
            k: self.linear(&format!("{a}.k_proj"), kv, dim)?,
            v: self.linear(&format!("{a}.v_proj"), kv, dim)?,
            o: self.linear(&format!("{a}.o_proj"), dim, dim)?,
            heads,
            norm2: self.norm(&format!("{prefix}.norm2"), dim, eps)?,
            mlp: self.mlp(&format!("{prefix}.mlp"), dim, dim * mlp_ratio, dim)?,
        })
    }
}

/// `act(x W^T + b)`.
pub struct Linear {
    weight: Tensor,
    bias: Option<Tensor>,
}

impl Linear {
    /// A layer of `weight` `[out, in]` and optional `bias` `[out]`, already uploaded.
    pub fn new(weight: Tensor, bias: Option<Tensor>) -> Linear {
        Linear { weight, bias }
    }

    /// Applies the layer, then `activation` (fused).
    pub fn apply(&self, b: &dyn Backend, x: &Tensor, activation: Activation) -> Result<Tensor> {
        Ok(b.matmul(
            x,
            &self.weight,
            self.bias.as_ref(),
            Matmul {
                trans_b: true,
                activation,
                ..Matmul::default()
            },
        )?)
    }
}

/// Layer norm over the last dimension.
pub struct Norm {
    gamma: Tensor,
    beta: Tensor,
    eps: f32,
}

impl Norm {
    /// A norm of gain `gamma` and shift `beta` (both `[dim]`, uploaded) and `eps`.
    pub fn new(gamma: Tensor, beta: Tensor, eps: f32) -> Norm {
        Norm { gamma, beta, eps }
    }

    /// Applies the norm.
    pub fn apply(&self, b: &dyn Backend, x: &Tensor) -> Result<Tensor> {
        Ok(b.layer_norm(x, &self.gamma, &self.beta, self.eps)?)
    }
}

/// `fc2(gelu(fc1(x)))` (erf GELU).
pub struct Mlp {
    fc1: Linear,
    fc2: Linear,
}

impl Mlp {
    /// Applies the MLP.
    pub fn apply(&self, b: &dyn Backend, x: &Tensor) -> Result<Tensor> {
        let h = self.fc1.apply(b, x, Activation::Gelu)?;
        self.fc2.apply(b, &h, Activation::None)
    }
}

/// `gelu(norm(proj(x)))` (the backbone's `Projection`).
pub struct Projection {
    /// `proj`.
    pub proj: Linear,
    /// `norm`.
    pub norm: Norm,
}

impl Projection {
    /// Loads `prefix.proj` and `prefix.norm`.
    pub fn load(
        l: &mut Loader<'_>,
        prefix: &str,
        inp: usize,
        out: usize,
        eps: f64,
    ) -> Result<Projection> {
        Ok(Projection {
            proj: l.linear(&format!("{prefix}.proj"), inp, out)?,
            norm: l.norm(&format!("{prefix}.norm"), out, eps)?,
        })
    }

    /// Applies it.
    pub fn apply(&self, b: &dyn Backend, x: &Tensor) -> Result<Tensor> {
        let h = self
            .norm
            .apply(b, &self.proj.apply(b, x, Activation::None)?)?;
        Ok(b.activation(&h, Activation::Gelu)?)
    }
}

/// Pre-norm transformer block: `x += o(attend(q(n1 x), k(kv), v(kv)))` with `kv =
/// norm_context(context)` (cross) or `n1 x` (self), then `x += mlp(norm2(x))`.
pub struct Block {
    norm1: Norm,
    norm_context: Option<Norm>,
    q: Linear,
    k: Linear,
    v: Linear,
    o: Linear,
    heads: usize,
    norm2: Norm,
    mlp: Mlp,
}

impl Block {
    /// Applies the block to `x` `[B, n, dim]`, attending to `context` `[B, m, kv]` (a
    /// cross block) or to `x` itself, keys masked by `mask` `[B, keys]` (1 = attend).
    pub fn apply(
        &self,
        b: &dyn Backend,
        x: &Tensor,
        context: Option<&Tensor>,
        mask: Option<&Tensor>,
    ) -> Result<Tensor> {
        let h = self.norm1.apply(b, x)?;
        let kv = match (&self.norm_context, context) {
            (Some(n), Some(c)) => n.apply(b, c)?,
            _ => h.clone(),
        };
        let q = self.q.apply(b, &h, Activation::None)?;
        let k = self.k.apply(b, &kv, Activation::None)?;
        let v = self.v.apply(b, &kv, Activation::None)?;
        let a = b.attention(
            &q,
            &k,
            &v,
            mask,
            Attention {
                heads: self.heads,
                scale: None,
            },
        )?;
        let x = b.add(x, &self.o.apply(b, &a, Activation::None)?)?;
        let m = self.mlp.apply(b, &self.norm2.apply(b, &x)?)?;
        Ok(b.add(&x, &m)?)
    }
}
