//! Which mask each target image gets (`deform --mask`, `eval --mask auto`): a mask file,
//! the image's own alpha, one found by the salient-object network
//! (`godeform_model::salient`), or none for a render on one background colour.

use std::cell::OnceCell;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result};
use godeform_core::io::image::read_mask;
use godeform_core::render::Image;
use godeform_gpu::Backend;
use godeform_model::isolate::border_colour;
use godeform_model::salient::{self, PixelBox, SalientNet};

/// A `--mask` value: `auto`, `none`, or a mask file (`./auto`, `./none` for files of
/// those names).
#[derive(Clone, Debug, PartialEq)]
pub enum MaskArg {
    /// Found by the salient-object network.
    Auto,
    /// No mask: the image is seen as it is.
    Nothing,
    /// Read from this file.
    File(PathBuf),
}

impl From<PathBuf> for MaskArg {
    fn from(p: PathBuf) -> MaskArg {
        match p.to_str() {
            Some("auto") => MaskArg::Auto,
            Some("none") => MaskArg::Nothing,
            _ => MaskArg::File(p),
        }
    }
}

/// An object's mask and what it came from (for messages).
pub struct ObjectMask {
    /// The mask, the image's size.
    pub mask: Image<bool>,
    /// `"its alpha"`, the mask file, or `"the automatic mask"`.
    pub source: String,
}

/// The salient-object network, loaded when first needed.
pub struct MaskFinder {
    weights: Option<PathBuf>,
    backend: Arc<dyn Backend>,
    region: Option<PixelBox>,
    net: OnceCell<SalientNet>,
}

impl MaskFinder {
    /// The network at `weights` (default: [`salient::TUNED`] in assets/salient/) on `backend`,
    /// looking inside `region` when given (`--box`).
    pub fn new(
        weights: Option<PathBuf>,
        backend: Arc<dyn Backend>,
        region: Option<PixelBox>,
    ) -> Self {
        MaskFinder {
            weights,
            backend,
            region,
            net: OnceCell::new(),
        }
    }

    fn net(&self) -> Result<&SalientNet> {
        if let Some(net) = self.net.get() {
            return Ok(net);
        }
        let path = match &self.weights {
            Some(p) => p.clone(),
            None => salient::default_weights()?,
        };
        let net = SalientNet::open(&path, Arc::clone(&self.backend))?;
        Ok(self.net.get_or_init(|| net))
    }

    /// The object's mask in `image` (from `path`), found by the network.
    pub fn find(&self, path: &Path, image: &Image<[u8; 3]>) -> Result<ObjectMask> {
        let mask = self
            .net()?
            .mask(image, self.region)
            .with_context(|| format!("finding the object's mask in {}", path.display()))?;
        Ok(ObjectMask {
            mask,
            source: "the automatic mask".into(),
        })
    }

    /// The mask of the image at `path` (`image`, with `cutout` its alpha when it has a
    /// transparent background): `given`'s (none for `none`); else found by the network
    /// when a box is set;
    /// else its alpha; else none when its border is one colour (a render, seen as it is);
    /// else found by the network.
    pub fn object_mask(
        &self,
        path: &Path,
        image: &Image<[u8; 3]>,
        cutout: Option<Image<bool>>,
        given: Option<&MaskArg>,
    ) -> Result<Option<ObjectMask>> {
        let file = |p: &PathBuf| -> Result<ObjectMask> {
            let mask = read_mask(p)?;
            if (mask.width, mask.height) != (image.width, image.height) {
                anyhow::bail!(
                    "{}: the mask is {} x {} but the image {} is {} x {}",
                    p.display(),
                    mask.width,
                    mask.height,
                    path.display(),
                    image.width,
                    image.height
                );
            }
            Ok(ObjectMask {
                mask,
                source: p.display().to_string(),
            })
        };
        Ok(Some(match (given, cutout) {
            (Some(MaskArg::File(p)), _) => file(p)?,
            (Some(MaskArg::Auto), _) => self.find(path, image)?,
            (Some(MaskArg::Nothing), _) => return Ok(None),
            (None, _) if self.region.is_some() => self.find(path, image)?,
            (None, Some(alpha)) => {
                note!(
                    "godeform: {} has a transparent background: its alpha is the object's mask",
                    path.display()
                );
                ObjectMask {
                    mask: alpha,
                    source: "its alpha".into(),
                }
            }
            (None, None) => {
                if border_colour(image).is_ok() {
                    return Ok(None);
                }
                note!(
                    "godeform: {}'s border is not one colour: finding the object's mask (--mask auto)",
                    path.display()
                );
                self.find(path, image)?
            }
        }))
    }
}
