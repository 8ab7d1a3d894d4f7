//! The CPU backend: gemm for matrix products, rayon for the row-wise kernels.

use std::sync::Arc;

use rayon::prelude::*;

use crate::error::Result;
use crate::ops::{self, Activation, Backend, Matmul};
use crate::tensor::{Storage, Tensor, check_len};

/// The CPU backend, always available.
#[derive(Clone, Copy, Debug, Default)]
pub struct Cpu;

fn host(shape: Vec<usize>, data: Vec<f32>) -> Tensor {
    Tensor {
        shape,
        storage: Storage::Host(Arc::new(data)),
    }
}

/// Rows per rayon task for the row-wise kernels.
const ROWS_PER_TASK: usize = 8;

impl Backend for Cpu {
    fn name(&self) -> String {
        format!("CPU ({} threads)", rayon::current_num_threads())
    }

    fn upload(&self, data: &[f32], shape: &[usize]) -> Result<Tensor> {
        check_len("upload", shape, data.len())?;
        Ok(host(shape.to_vec(), data.to_vec()))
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
        let mut out = vec![0f32; d.batch * d.m * d.n];
        // Strides (in elements) of op(A) as m x k and op(B) as k x n.
        let (a_rs, a_cs) = if spec.trans_a { (1, d.m) } else { (d.k, 1) };
        let (b_rs, b_cs) = if spec.trans_b { (1, d.k) } else { (d.n, 1) };
        for bi in 0..d.batch {
            let a_mat = &av[bi * d.m * d.k..(bi + 1) * d.m * d.k];
            let b_off = if d.b_batched { bi * d.k * d.n } else { 0 };
            let b_mat = &bv[b_off..b_off + d.k * d.n];
            let o = &mut out[bi * d.m * d.n..(bi + 1) * d.m * d.n];
            if d.k > 0 {
                // SAFETY: the pointers cover m*k, k*n and m*n values with the given strides
                // (checked by `dims`), and the output does not alias the inputs.
                unsafe {
                    gemm::gemm(
                        d.m,
                        d.n,
                        d.k,
                        o.as_mut_ptr(),
                        1,
                        d.n as isize,
                        false,
                        a_mat.as_ptr(),
                        a_cs as isize,
                        a_rs as isize,
                        b_mat.as_ptr(),
                        b_cs as isize,
                        b_rs as isize,
                        0.0,
                        1.0,
                        false,
                        false,
                        false,
                        gemm::Parallelism::Rayon(0),
                    );
                }
            }
        }
        if bias.is_some() || spec.activation != Activation::None {
            out.par_chunks_mut(d.n.max(1)).for_each(|row| {
                for (j, v) in row.iter_mut().enumerate() {
                    *v = spec.activation.apply(*v + bias.map_or(0.0, |b| b[j]));
                }
            });
        }
        Ok(host(d.out_shape, out))
    }

    fn layer_norm(&self, x: &Tensor, gamma: &Tensor, beta: &Tensor, eps: f32) -> Result<Tensor> {
        let (_, cols) = ops::check_norm_params(x, gamma, beta)?;
        let (xv, g, b) = (
            x.host("layer_norm")?,
            gamma.host("layer_norm")?,
            beta.host("layer_norm")?,
        );
        let mut out = vec![0f32; xv.len()];
        out.par_chunks_mut(cols.max(1))
            .zip(xv.par_chunks(cols.max(1)))
            .with_min_len(ROWS_PER_TASK)
            .for_each(|(o, r)| {
                let mean = r.iter().sum::<f32>() / cols as f32;
                let var = r.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / cols as f32;
                let inv = 1.0 / (var + eps).sqrt();
                for j in 0..cols {
                    o[j] = (r[j] - mean) * inv * g[j] + b[j];
                }
            });
        Ok(host(x.shape.clone(), out))
    }

    fn activation(&self, x: &Tensor, activation: Activation) -> Result<Tensor> {
        let out = x
            .host("activation")?
            .par_iter()
            .map(|&v| activation.apply(v))
            .collect();
        Ok(host(x.shape.clone(), out))
    }

    fn add(&self, a: &Tensor, b: &Tensor) -> Result<Tensor> {
        ops::same_shape("add", a, b)?;
        let out = a
            .host("add")?
            .par_iter()
            .zip(b.host("add")?)
            .map(|(x, y)| x + y)
            .collect();
        Ok(host(a.shape.clone(), out))
    }

    fn scale(&self, x: &Tensor, s: f32) -> Result<Tensor> {
        let out = x.host("scale")?.par_iter().map(|&v| v * s).collect();
        Ok(host(x.shape.clone(), out))
    }

    fn softmax(&self, x: &Tensor) -> Result<Tensor> {
        let (_, cols) = x.rows_cols("softmax")?;
        let xv = x.host("softmax")?;
        let mut out = vec![0f32; xv.len()];
        out.par_chunks_mut(cols.max(1))
            .zip(xv.par_chunks(cols.max(1)))
            .with_min_len(ROWS_PER_TASK)
            .for_each(|(o, r)| {
                let max = r.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let mut sum = 0.0;
                for (o, &v) in o.iter_mut().zip(r) {
                    *o = (v - max).exp();
                    sum += *o;
                }
                for o in o.iter_mut() {
                    *o /= sum;
                }
            });
        Ok(host(x.shape.clone(), out))
    }

    fn concat(&self, parts: &[&Tensor]) -> Result<Tensor> {
        let shape = ops::concat_shape(parts)?;
        let cols = shape[shape.len() - 1];
        let rows: usize = shape[..shape.len() - 1].iter().product();
        let mut out = vec![0f32; rows * cols];
        let mut offset = 0;
        for p in parts {
            let (_, pc) = p.rows_cols("concat")?;
            let pv = p.host("concat")?;
            for r in 0..rows {
                out[r * cols + offset..r * cols + offset + pc]
                    .copy_from_slice(&pv[r * pc..(r + 1) * pc]);
            }
            offset += pc;
        }
        Ok(host(shape, out))
    }

    fn gather_rows(&self, x: &Tensor, indices: &[u32]) -> Result<Tensor> {
        let (rows, cols) = x.rows_cols("gather_rows")?;
        ops::check_rows(indices, rows)?;
        let xv = x.host("gather_rows")?;
        let mut out = Vec::with_capacity(indices.len() * cols);
        for &i in indices {
            out.extend_from_slice(&xv[i as usize * cols..(i as usize + 1) * cols]);
        }
        Ok(host(vec![indices.len(), cols], out))
    }
}
