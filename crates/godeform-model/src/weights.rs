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

/// FNV-1a (64 bit) of `bytes`, in hex.
fn fnv1a(bytes: &[u8]) -> String {
    format!(
        "{:016x}",
        bytes
            .iter()
            .fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ u64::from(b))
                .wrapping_mul(0x0100_0000_01b3))
    )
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

    /// The weights of a Hugging Face checkpoint folder: `model.safetensors`, or the
    /// shards a `model.safetensors.index.json` names (its `weight_map`, key to file),
    /// merged; every key must be in the shard the index gives it, and the shards must be
    /// plain file names in `dir`. A folder with only `pytorch_model.bin` (a pickle, which
    /// is not read) is an error that says how to convert it.
    pub fn read_pretrained(dir: &Path) -> Result<Weights> {
        let single = dir.join("model.safetensors");
        if single.exists() {
            return Weights::read(&single);
        }
        let index_path = dir.join("model.safetensors.index.json");
        if !index_path.exists() {
            let reason = if dir.join("pytorch_model.bin").exists() {
                "holds only pytorch_model.bin, a pickle, which godeform does not read; \
                 convert it once with `python -c \"from transformers import AutoModel; \
                 AutoModel.from_pretrained('DIR').save_pretrained('DIR', safe_serialization=True)\"`"
            } else {
                "has neither model.safetensors nor model.safetensors.index.json"
            };
            return Err(Error::Weights {
                file: dir.display().to_string(),
                reason: reason.into(),
            });
        }
        let index_file = index_path.display().to_string();
        let text = std::fs::read_to_string(&index_path).map_err(|error| Error::Read {
            file: index_file.clone(),
            error,
        })?;
        let bad = |reason: String| Error::Weights {
            file: index_file.clone(),
            reason,
        };
        let index: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| bad(format!("not JSON: {e}")))?;
        let map = index
            .get("weight_map")
            .and_then(|m| m.as_object())
            .ok_or_else(|| bad("no \"weight_map\" object".into()))?;
        let mut shards: BTreeMap<&str, BTreeSet<&str>> = BTreeMap::new();
        for (key, shard) in map {
            let shard = shard
                .as_str()
                .ok_or_else(|| bad(format!("weight_map[{key:?}] is not a file name")))?;
            godeform_core::paths::check_name("shard", shard)
                .map_err(|e| bad(format!("weight_map[{key:?}]: {e}")))?;
            shards.entry(shard).or_default().insert(key.as_str());
        }
        if shards.is_empty() {
            return Err(bad("the weight_map is empty".into()));
        }
        let mut merged: Option<Weights> = None;
        let mut digests = String::new();
        for (shard, keys) in &shards {
            let w = Weights::read(&dir.join(shard))?;
            let held: BTreeSet<&str> = w.tensors.keys().map(String::as_str).collect();
            if let Some(key) = keys.difference(&held).next() {
                return Err(bad(format!(
                    "{key} is not in {shard}, where the index puts it"
                )));
            }
            if let Some(key) = held.difference(keys).next() {
                return Err(bad(format!(
                    "{shard} holds {key}, which the index does not put there"
                )));
            }
            digests.push_str(&w.digest);
            match merged.as_mut() {
                None => {
                    merged = Some(Weights {
                        file: dir.display().to_string(),
                        ..w
                    })
                }
                Some(m) => {
                    m.metadata.extend(w.metadata);
                    m.tensors.extend(w.tensors);
                }
            }
        }
        let mut merged = merged.ok_or_else(|| bad("the weight_map is empty".into()))?;
        merged.digest = fnv1a(digests.as_bytes());
        Ok(merged)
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
        let digest = fnv1a(bytes);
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

    /// Runs `f` with `prefix` prepended to the keys it asks for (after any prefix already
    /// in force: scopes nest), and restores the prefix afterwards, whether `f` succeeded
    /// or not (`"encoder."` for the image encoder inside the network's file).
    pub fn scoped<T>(
        &mut self,
        prefix: &str,
        f: impl FnOnce(&mut Weights) -> Result<T>,
    ) -> Result<T> {
        let outer = self.prefix.len();
        self.prefix.push_str(prefix);
        let out = f(self);
        self.prefix.truncate(outer);
        out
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scopes_nest_and_end_even_when_their_body_fails() -> Result<()> {
        let mut w = Weights::synthetic(1);
        w.scoped("a.", |w| w.scoped("b.", |w| w.take("x", &[2])))?;
        assert!(w.contains("a.b.x") && !w.contains("b.x") && !w.contains("x"));
        let failed: Result<()> = w.scoped("c.", |w| {
            w.take("y", &[1])?;
            Err(Error::input("test", "fails"))
        });
        assert!(failed.is_err() && w.contains("c.y"));
        // The failed scope's prefix is gone.
        w.take("z", &[1])?;
        assert!(w.contains("z") && !w.contains("c.z"));
        Ok(())
    }
}
