//! Named weight tensors from safetensors files, with errors that name the file and key.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use safetensors::{Dtype, SafeTensors};

use crate::error::{Error, Result};

/// Every tensor of a safetensors file as f32, by key; `take` records which were used.
pub struct Weights {
    file: String,
    prefix: String,
    /// For [`Weights::synthetic`]: the generator of the values of absent keys.
    synthetic: Option<godeform_core::rng::Rng>,
    /// The file's `__metadata__` strings.
    pub metadata: BTreeMap<String, String>,
    /// FNV-1a (64 bit) of the file's bytes, in hex: names these exact weights (caches
    /// derived from them record it).
    pub digest: String,
    tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
    used: BTreeSet<String>,
}

/// IEEE half precision to f32 (exact).
fn f16_to_f32(bits: u16) -> f32 {
    let negative = bits >> 15 == 1;
    let exp = u32::from((bits >> 10) & 0x1f);
    let mant = u32::from(bits & 0x3ff);
    let sign = u32::from(negative) << 31;
    match exp {
        // Zero and subnormals: mant * 2^-24.
        0 => {
            let v = mant as f32 * 2f32.powi(-24);
            if negative { -v } else { v }
        }
        0x1f => f32::from_bits(sign | 0x7f80_0000 | (mant << 13)),
        e => f32::from_bits(sign | ((e + 112) << 23) | (mant << 13)),
    }
}

impl Weights {
    /// Reads `path` (safetensors; F32, F16, BF16 and F64 tensors are converted to f32).
    pub fn read(path: &Path) -> Result<Weights> {
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|error| Error::Read {
            file: file.clone(),
            error,
        })?;
        Weights::parse(&bytes, file)
    }

    /// Parses safetensors `bytes`; `file` names them in errors.
    pub fn parse(bytes: &[u8], file: String) -> Result<Weights> {
        let st = SafeTensors::deserialize(bytes).map_err(|e| Error::Weights {
            file: file.clone(),
            reason: format!("not a safetensors file: {e}"),
        })?;
        let metadata = SafeTensors::read_metadata(bytes)
            .ok()
            .and_then(|(_, m)| m.metadata().clone())
            .map(|m| m.into_iter().collect())
            .unwrap_or_default();
        let digest = format!(
            "{:016x}",
            bytes
                .iter()
                .fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ u64::from(b))
                    .wrapping_mul(0x0100_0000_01b3))
        );
        let mut tensors = BTreeMap::new();
        for (name, view) in st.tensors() {
            let data = view.data();
            let values: Vec<f32> = match view.dtype() {
                Dtype::F32 => data
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
                Dtype::F64 => data
                    .chunks_exact(8)
                    .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])) as f32)
                    .collect(),
                Dtype::F16 => data
                    .chunks_exact(2)
                    .map(|c| f16_to_f32(u16::from_le_bytes([c[0], c[1]])))
                    .collect(),
                Dtype::BF16 => data
                    .chunks_exact(2)
                    .map(|c| f32::from_bits(u32::from(u16::from_le_bytes([c[0], c[1]])) << 16))
                    .collect(),
                other => {
                    return Err(Error::Weights {
                        file,
                        reason: format!("tensor {name} has dtype {other:?}; expected a float type"),
                    });
                }
            };
            tensors.insert(name, (view.shape().to_vec(), values));
        }
        Ok(Weights {
            file,
            synthetic: None,
            prefix: String::new(),
            metadata,
            digest,
            tensors,
            used: BTreeSet::new(),
        })
    }

    /// Random weights for benchmarks and tests: every key asked for exists with the
    /// shape asked for, normal values of standard deviation 0.02 (norm gains 1), seeded.
    pub fn synthetic(seed: u64) -> Weights {
        Weights {
            file: format!("<synthetic weights, seed {seed}>"),
            synthetic: Some(godeform_core::rng::Rng::new(seed)),
            prefix: String::new(),
            metadata: BTreeMap::new(),
            digest: format!("synthetic-{seed}"),
            tensors: BTreeMap::new(),
            used: BTreeSet::new(),
        }
    }

    /// The file the weights came from.
    pub fn file(&self) -> &str {
        &self.file
    }

    /// Whether `key` (after the prefix) is present.
    pub fn contains(&self, key: &str) -> bool {
        self.tensors.contains_key(&format!("{}{key}", self.prefix))
    }

    /// Prepends `prefix` to the keys of later calls (`"encoder."` for the image encoder
    /// inside the network's file; `""` for none).
    pub fn set_prefix(&mut self, prefix: &str) {
        self.prefix = prefix.to_owned();
    }

    /// The values of `key` (after the prefix), which must have exactly `shape`.
    pub fn take(&mut self, key: &str, shape: &[usize]) -> Result<Vec<f32>> {
        let key = &format!("{}{key}", self.prefix);
        if let Some(rng) = self.synthetic.as_mut()
            && !self.tensors.contains_key(key)
        {
            let n: usize = shape.iter().product();
            let gain = key.ends_with(".weight") && shape.len() == 1 && key.contains("norm");
            let values = (0..n)
                .map(|_| {
                    if gain {
                        1.0
                    } else {
                        0.02 * rng.normal() as f32
                    }
                })
                .collect();
            self.tensors.insert(key.clone(), (shape.to_vec(), values));
        }
        let (found, values) = self.tensors.get(key).ok_or_else(|| Error::Weights {
            file: self.file.clone(),
            reason: format!("missing tensor {key} (expected shape {shape:?})"),
        })?;
        if found != shape {
            return Err(Error::Weights {
                file: self.file.clone(),
                reason: format!("tensor {key} has shape {found:?}, expected {shape:?}"),
            });
        }
        self.used.insert(key.to_owned());
        Ok(values.clone())
    }

    /// The shape of `key` (after the prefix), if present.
    pub fn shape(&self, key: &str) -> Option<Vec<usize>> {
        self.tensors
            .get(&format!("{}{key}", self.prefix))
            .map(|(s, _)| s.clone())
    }

    /// Keys present but never taken.
    pub fn unused(&self) -> Vec<&str> {
        self.tensors
            .keys()
            .filter(|k| !self.used.contains(*k))
            .map(String::as_str)
            .collect()
    }
}
