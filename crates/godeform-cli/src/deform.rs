//! `godeform deform --template t.ply --image x.png`: the network's deformation of a
//! template onto the object in each image, with the outputs of every deformation
//! command (PLY in correspondence with the template, PNG panel, MCAP, JSON).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use godeform_core::fit::silhouette::{self, MaskTarget, Refinement};
use godeform_core::geometry::mesh_deform::{BoundMesh, MeshDeformOptions};
use godeform_core::io::camera_json::read_camera;
use godeform_core::io::image::{read_rgb_cutout, write_mask};
use godeform_core::io::{MESH_OUTPUT_EXTENSIONS, read_depth_map, read_mesh, write_mesh};
use godeform_core::render::Image;
use godeform_core::render::camera::{Camera, Intrinsics};
use godeform_model::isolate::{TRAINING_FILL, background_mask, isolate};
use godeform_model::refine::refine_with_depth;
use godeform_model::{GoDeform, PreparedTemplate};
use serde_json::json;

use crate::Format;
use crate::fit::{FitArgs, SilhouetteArgs};
use crate::masks::{MaskArg, MaskFinder, ObjectMask};
use crate::outputs::{
    Deformation, deformed_surface, isolated_mask, resized, with_outline, write_deformation_ply,
    write_mcap, write_panel, write_turntable,
};
use crate::recording::Recording;
use crate::report::{self, DeformRun, DeformedImage};
use crate::template::ModelArgs;

/// Arguments of `godeform deform`.
#[derive(clap::Args)]
pub struct Args {
    /// The template: prepared (`godeform template prepare`, .safetensors), a dataset shape
    /// folder, a mesh (PLY/OBJ) or a point-only PLY.
    #[arg(long)]
    template: PathBuf,
    /// Target images (PNG or JPEG, told by their first bytes). Repeatable.
    #[arg(long = "image")]
    images: Vec<PathBuf>,
    /// Object masks, one per target image in order (PNG or JPEG; covered where the alpha
    /// of a cut-out, or else the grey value, is above 127), `auto` to find it with the
    /// salient-object network (U-2-Net, assets/salient/), or `none` to see the image as
    /// it is (`auto` and `none` once for every image, or in an image's place; `./auto`
    /// for a file named so): the object is put on white and framed as in the training
    /// renders (centred, its larger side --mask-fill of the image). Without it, a cut-out image (a PNG or WebP with a transparent
    /// background) is masked by its own alpha, an image whose border is one colour (a
    /// render) is seen as it is, and any other image (a photo) has its mask found.
    #[arg(long = "mask")]
    masks: Vec<PathBuf>,
    /// Find the object's mask inside this pixel box, x0,y0,x1,y1 (x1 and y1 excluded),
    /// and keep its largest connected part there: picks one object of several. One box
    /// for every image without a mask file.
    #[arg(long = "box", value_name = "X0,Y0,X1,Y1")]
    region: Option<godeform_model::salient::PixelBox>,
    /// Write the mask each image was seen through (PNG; a render's pixels unlike its
    /// border colour); with several images, a folder.
    #[arg(long, value_name = "PNG")]
    mask_out: Option<PathBuf>,
    /// The salient-object network's ONNX file for automatic masks [default:
    /// assets/salient/u2netp-godeform.onnx, the small U-2-Net fine-tuned on renders;
    /// the original, u2netp.onnx, is fetched by scripts/setup.sh].
    #[arg(long, value_name = "ONNX")]
    mask_model: Option<PathBuf>,
    /// A text file listing masks, one path per line (relative to the file), after any
    /// --mask: one per target image, in the order of --image then --images-from.
    #[arg(long)]
    masks_from: Option<PathBuf>,
    /// The share of the image side a masked object's larger side spans in what the
    /// network sees [default: 0.53, the training renders' median].
    #[arg(long)]
    mask_fill: Option<f32>,
    /// Depth maps, one per target image in order (16-bit PNG in 1/10000 units as
    /// `godeform dataset` writes, or .npy camera z; 0 where nothing was seen): each
    /// deformation is refined against the depth's partial cloud (`model+fit`: the `fit`
    /// objective minimised from the prediction and from the template, the lower energy
    /// kept). Needs --camera.
    #[arg(long = "depth", requires = "cameras")]
    depths: Vec<PathBuf>,
    /// The camera of the depth maps (JSON as `godeform dataset` writes: intrinsics and
    /// world_from_camera in the template's frame), or with --pose-out the camera of the
    /// images (its intrinsics only): one for all, or one per image.
    #[arg(long = "camera")]
    cameras: Vec<PathBuf>,
    #[command(flatten)]
    refine: FitArgs,
    /// Estimate each object's pose in its image's camera from its mask (`model+refine`:
    /// render-and-compare of the prediction's silhouette, started from the template views
    /// most similar to the image, then the shape refined against the silhouette) and
    /// write it here as JSON (camera_from_object, the IoU reached, the energies), with
    /// the shape in the camera frame beside it (`.camera.ply`); with several images, a
    /// folder. The mask is the one the image was seen through (--mask, its alpha or the
    /// automatic one), else the pixels unlike the image's border colour (a render). The PLY, --render and --mcap outputs show the refined
    /// shape, the picture and recording at its pose over the image.
    #[arg(long, conflicts_with = "depths")]
    pose_out: Option<PathBuf>,
    /// With --pose-out and no --camera: the images' vertical field of view (degrees), a
    /// pinhole with square pixels and a centred principal point.
    #[arg(long, default_value_t = godeform_core::render::camera::TEMPLATE_FOV_DEGREES)]
    fov_degrees: f32,
    #[command(flatten)]
    silhouette: SilhouetteArgs,
    /// Or a robot recording (MCAP): deform on the camera frames of --topic.
    #[arg(long, requires_all = ["topic", "out_mcap"], conflicts_with_all = ["images", "images_from", "masks", "masks_from", "depths"])]
    mcap_in: Option<PathBuf>,
    /// The image topic of --mcap-in (sensor_msgs/msg/Image or CompressedImage in CDR,
    /// foxglove.RawImage or CompressedImage in JSON or protobuf).
    #[arg(long)]
    topic: Option<String>,
    /// Deform on every k-th frame of the topic.
    #[arg(long, default_value_t = 1)]
    every: usize,
    /// The output recording: every message of the input (all channels) and, at each
    /// processed frame's time, the deformed template as a Foxglove point cloud
    /// (`/godeform/deformed`, object frame) and `/tf` placing the camera (the image's
    /// `frame_id`) in the object's frame as the template view the network took as primary.
    #[arg(long)]
    out_mcap: Option<PathBuf>,
    /// A text file listing target images, one path per line (relative to the file).
    #[arg(long)]
    images_from: Option<PathBuf>,
    #[command(flatten)]
    model: ModelArgs,
    /// Euler steps of the flow (1 is the paper's).
    #[arg(long, default_value_t = 1)]
    steps: usize,
    /// Images encoded per batch.
    #[arg(long, default_value_t = 8)]
    batch: usize,
    /// Output PLY (one image), or folder for `<image stem>.ply` (several; default
    /// `deformed/`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also write a PNG panel (image, template, result; with --pose-out the result over
    /// the image, all from the image's estimated viewpoint, else from the closest
    /// template view), labelled, with the correspondence colours' legend; with several
    /// images, a folder.
    #[arg(long)]
    render: Option<PathBuf>,
    /// Also write an animated PNG (APNG) of the result turning about its up axis; with
    /// several images, a folder.
    #[arg(long, value_name = "PNG")]
    turntable: Option<PathBuf>,
    /// Also write an MCAP recording (Foxglove); with several images, a folder.
    #[arg(long)]
    mcap: Option<PathBuf>,
    /// Also write the deformed template mesh (.ply, .obj or .glb, by extension; with
    /// several images, a folder of PLYs): the template's surface moved through the
    /// deformed points (split where its edges are longer than the points' spacing, ARAP
    /// elsewhere), with the correspondence colour per vertex; drawn in --render.
    #[arg(long, value_name = "MESH")]
    mesh_out: Option<PathBuf>,
    /// The template's surface for --mesh-out when --template has none of its own (a
    /// prepared .safetensors or a point-only PLY): a mesh file the template's points
    /// were sampled from [default: a shape folder's mesh.ply, or the template mesh].
    #[arg(long, value_name = "MESH", requires = "mesh_out")]
    template_mesh: Option<PathBuf>,
    /// Print the time, FLOPs and GFLOP/s of each stage (summed over the images) on
    /// stderr (in the JSON with --format json).
    #[arg(long)]
    profile: bool,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Text)]
    format: Format,
}

/// `given`, then the paths listed in `list` (one per line, relative to the list; blank
/// lines and `#` comments skipped).
fn paths(given: &[PathBuf], list: Option<&Path>) -> Result<Vec<PathBuf>> {
    let mut out = given.to_vec();
    if let Some(list) = list {
        let text = std::fs::read_to_string(list)
            .with_context(|| format!("{}: cannot read", list.display()))?;
        let base = list.parent().unwrap_or(Path::new("."));
        out.extend(
            text.lines()
                .map(str::trim)
                .filter(|l| !l.is_empty() && !l.starts_with('#'))
                .map(|l| base.join(l)),
        );
    }
    Ok(out)
}

fn image_list(args: &Args) -> Result<Vec<PathBuf>> {
    let images = paths(&args.images, args.images_from.as_deref())?;
    if images.is_empty() {
        bail!("no target image: give --image x.png (repeatable) or --images-from list.txt");
    }
    Ok(images)
}

/// Images smaller than this on a side get a warning: the network sees them upscaled.
const SMALL_IMAGE: u32 = 32;

/// A target image as given, its object's mask (none for a render) and what the network
/// sees: the image isolated by the mask, or as it is.
struct Target {
    image: Image<[u8; 3]>,
    mask: Option<ObjectMask>,
    input: Image<[u8; 3]>,
}

/// The target image at `path` and its mask ([`MaskFinder::object_mask`]).
fn target_image(
    path: &Path,
    given: Option<&MaskArg>,
    fill: f32,
    finder: &MaskFinder,
) -> Result<Target> {
    let (image, cutout) = read_rgb_cutout(path)?;
    if image.width.min(image.height) < SMALL_IMAGE {
        eprintln!(
            "godeform: warning: {} is only {} x {} pixels; the network sees it upscaled to its input size, and the shape it gives is a guess",
            path.display(),
            image.width,
            image.height
        );
    }
    let mask = finder.object_mask(path, &image, cutout, given)?;
    let input = match &mask {
        Some(m) => isolate(&image, &m.mask, fill)
            .with_context(|| format!("{} with the mask {}", path.display(), m.source))?,
        None => image.clone(),
    };
    Ok(Target { image, mask, input })
}

/// Pictures are drawn at least this many pixels wide.
const DISPLAY_SIZE: u32 = 256;

/// `camera` with its image enlarged to [`DISPLAY_SIZE`] when smaller (same view).
fn display_camera(camera: &Camera) -> Camera {
    let k = camera.intrinsics;
    let scale = (DISPLAY_SIZE as f32 / k.width as f32).max(1.0);
    let (w, h) = (
        (k.width as f32 * scale).round() as u32,
        (k.height as f32 * scale).round() as u32,
    );
    Camera {
        intrinsics: k.resized(w, h),
        ..*camera
    }
}

/// The output name of each image: its file stem, or, where stems repeat (`a/rgb.png`,
/// `b/rgb.png`), `<folder>_<stem>`, or, where those repeat too, `<index>_<stem>`.
fn output_names(images: &[PathBuf]) -> Vec<String> {
    let part = |p: &Path, parent: bool| {
        let q = if parent { p.parent().unwrap_or(p) } else { p };
        let name = if parent { q.file_name() } else { q.file_stem() };
        name.map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "image".into())
    };
    let unique = |names: &[String]| {
        names.iter().collect::<std::collections::HashSet<_>>().len() == names.len()
    };
    let stems: Vec<String> = images.iter().map(|p| part(p, false)).collect();
    if unique(&stems) {
        return stems;
    }
    let with_folder: Vec<String> = images
        .iter()
        .zip(&stems)
        .map(|(p, s)| format!("{}_{s}", part(p, true)))
        .collect();
    if unique(&with_folder) {
        return with_folder;
    }
    stems
        .iter()
        .enumerate()
        .map(|(i, s)| format!("{i:04}_{s}"))
        .collect()
}

/// Where output `ext` of the image named `name` goes: the path itself for one image,
/// else `<path>/<name>.<ext>`.
fn output(path: &Path, many: bool, name: &str, ext: &str) -> Result<PathBuf> {
    if !many {
        return Ok(path.to_owned());
    }
    std::fs::create_dir_all(path).with_context(|| format!("{}: cannot create", path.display()))?;
    Ok(path.join(format!("{name}.{ext}")))
}

/// Refuses, before any work, an output that cannot be written where it is asked for:
/// with one image, a file path whose folder does not exist or that is a folder; with
/// several, a folder path that is a file or cannot be created (the folders are made here). (A write that fails later still names the
/// files written before it: [`stopped_after`].)
fn check_destinations(args: &Args, out_base: &Path, many: bool) -> Result<()> {
    let named = [
        ("--out", Some(out_base)),
        ("--mask-out", args.mask_out.as_deref()),
        ("--pose-out", args.pose_out.as_deref()),
        ("--mesh-out", args.mesh_out.as_deref()),
        ("--render", args.render.as_deref()),
        ("--turntable", args.turntable.as_deref()),
        ("--mcap", args.mcap.as_deref()),
    ];
    for (flag, path) in named {
        let Some(path) = path else { continue };
        if many {
            if path.exists() && !path.is_dir() {
                bail!(
                    "{flag} {}: is a file; with several images it is the folder their outputs go in",
                    path.display()
                );
            }
            std::fs::create_dir_all(path)
                .with_context(|| format!("{flag} {}: cannot create the folder", path.display()))?;
            continue;
        }
        if path.is_dir() {
            bail!("{flag} {}: is a folder; give a file name", path.display());
        }
        let folder = match path.parent() {
            Some(f) if !f.as_os_str().is_empty() => f,
            _ => Path::new("."),
        };
        if !folder.is_dir() {
            bail!(
                "{flag} {}: the folder {} does not exist",
                path.display(),
                folder.display()
            );
        }
    }
    Ok(())
}

/// The error of a run that failed after writing some of its outputs, naming them: each
/// is complete (written atomically), but the run's output is not.
fn stopped_after(e: anyhow::Error, done: &[DeformedImage], partial: &[PathBuf]) -> anyhow::Error {
    let mut notes = Vec::new();
    if !done.is_empty() {
        notes.push(format!(
            "the outputs of the {} images before it are complete",
            done.len()
        ));
    }
    if !partial.is_empty() {
        let names: Vec<String> = partial.iter().map(|p| p.display().to_string()).collect();
        notes.push(format!("this image's {} were written", names.join(", ")));
    }
    if notes.is_empty() {
        return e;
    }
    e.context(format!("stopped ({})", notes.join("; ")))
}

/// The depth map and camera of each image (`--depth`, `--camera`), checked for count.
fn depth_inputs(args: &Args, images: usize) -> Result<Vec<(Image<f32>, Camera)>> {
    if args.depths.is_empty() {
        if !args.cameras.is_empty() && args.pose_out.is_none() {
            bail!("--camera is the camera of --depth or of --pose-out: give one of them too");
        }
        return Ok(Vec::new());
    }
    if args.depths.len() != images {
        bail!(
            "{} depth maps for {images} target images: give one --depth per image, in the same order",
            args.depths.len()
        );
    }
    if args.cameras.len() != 1 && args.cameras.len() != images {
        bail!(
            "{} cameras for {images} depth maps: give one --camera for all or one per image",
            args.cameras.len()
        );
    }
    args.depths
        .iter()
        .enumerate()
        .map(|(i, d)| {
            let c = &args.cameras[i.min(args.cameras.len() - 1)];
            let (depth, camera) = (read_depth_map(d)?, read_camera(c)?);
            let k = camera.intrinsics;
            if (depth.width, depth.height) != (k.width, k.height) {
                bail!(
                    "{}: {} x {} pixels, but the camera {} is {} x {}",
                    d.display(),
                    depth.width,
                    depth.height,
                    c.display(),
                    k.width,
                    k.height
                );
            }
            Ok((depth, camera))
        })
        .collect()
}

/// The intrinsics of image `i` for `--pose-out`: its `--camera`'s, else the default
/// field of view at the mask's size.
fn pose_intrinsics(args: &Args, i: usize, mask: &Image<bool>) -> Result<Intrinsics> {
    if args.cameras.is_empty() {
        return Ok(Intrinsics::from_fov(
            args.fov_degrees,
            mask.width,
            mask.height,
        )?);
    }
    if args.cameras.len() != 1 && args.cameras.len() <= i {
        bail!(
            "{} cameras for more images: give one --camera for all or one per image",
            args.cameras.len()
        );
    }
    let path = &args.cameras[i.min(args.cameras.len() - 1)];
    let k = read_camera(path)?.intrinsics;
    if (k.width, k.height) != (mask.width, mask.height) {
        bail!(
            "{}: the camera's image is {}x{}, but the mask is {}x{}",
            path.display(),
            k.width,
            k.height,
            mask.width,
            mask.height
        );
    }
    Ok(k)
}

/// An object's pose and refined shape from its mask (`--pose-out`).
struct Posed {
    refinement: Refinement,
    /// The image's camera placed so that the object frame is its world:
    /// `world_from_camera` is the inverse of the estimated camera_from_object.
    camera: Camera,
    /// The template view the winning pose started from.
    view: usize,
}

/// `model+refine` of `prediction` against `mask`, the mask of the image at `image_path`.
fn pose_from_mask(
    args: &Args,
    i: usize,
    image_path: &Path,
    mask: &Image<bool>,
    prediction: &[godeform_core::Vec3],
    ranking: &[usize],
    rig: &[Camera],
) -> Result<Posed> {
    let intrinsics = pose_intrinsics(args, i, mask)?;
    let options = args.silhouette.options(&args.refine);
    let target = MaskTarget::new(mask, &options)
        .with_context(|| format!("the mask of {}", image_path.display()))?;
    let rotations: Vec<_> = ranking
        .iter()
        .map(|&v| rig[v].camera_from_world().rotation)
        .collect();
    let refinement = silhouette::refine(prediction, &target, &intrinsics, &rotations, &options)
        .with_context(|| {
            format!(
                "estimating the pose from the mask of {}",
                image_path.display()
            )
        })?;
    let camera = Camera {
        intrinsics,
        world_from_camera: refinement.pose.camera_from_object.inverse(),
    };
    let view = ranking[refinement.pose.candidate];
    Ok(Posed {
        refinement,
        camera,
        view,
    })
}

/// The fields of a pose JSON (`deform --pose-out`) that its readers use.
#[derive(serde::Deserialize)]
struct PoseFile {
    camera_from_object: [[f32; 4]; 4],
    /// The camera's intrinsics (written by `--pose-out`; absent from a hand-made pose).
    intrinsics: Option<serde_json::Value>,
}

/// A pose JSON written by `--pose-out` (or by hand: only `camera_from_object` is needed).
pub struct PoseInput {
    /// The object's pose in the camera.
    pub camera_from_object: godeform_core::render::camera::Pose,
    /// The camera at that pose, when the file gives its intrinsics.
    pub camera: Option<Camera>,
}

/// Reads a pose JSON (untrusted: camera_from_object must be a rigid transform, the
/// intrinsics those of a camera JSON).
pub fn read_pose(path: &Path) -> Result<PoseInput> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    let file: PoseFile =
        godeform_core::io::parse_json("pose", &text).with_context(|| path.display().to_string())?;
    let camera_from_object =
        godeform_core::render::camera::Pose::from_rows(&file.camera_from_object)
            .with_context(|| format!("{}: camera_from_object", path.display()))?;
    let camera = match file.intrinsics {
        Some(serde_json::Value::Object(mut k)) => {
            k.insert(
                "world_from_camera".into(),
                json!(camera_from_object.inverse().to_rows()),
            );
            let camera = godeform_core::io::camera_json::camera_from_json(
                &serde_json::Value::Object(k).to_string(),
            )
            .with_context(|| format!("{}: intrinsics", path.display()))?;
            Some(camera)
        }
        Some(_) => bail!("{}: intrinsics: expected an object", path.display()),
        None => None,
    };
    Ok(PoseInput {
        camera_from_object,
        camera,
    })
}

/// Writes the pose JSON at `path` and the shape in the camera frame beside it.
fn write_pose(path: &Path, template: &PreparedTemplate, p: &Posed) -> Result<serde_json::Value> {
    let r = &p.refinement;
    let pose = r.pose.camera_from_object;
    let in_camera = |points: &[godeform_core::Vec3]| -> Vec<godeform_core::Vec3> {
        points.iter().map(|&q| pose.apply(q)).collect()
    };
    if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent)
            .with_context(|| format!("{}: cannot create", parent.display()))?;
    }
    let ply = path.with_extension("camera.ply");
    write_deformation_ply(
        &ply,
        &in_camera(&template.points),
        &in_camera(&r.points),
        Some(&template.source_index),
    )?;
    let k = p.camera.intrinsics;
    let value = json!({
        "camera_from_object": pose.to_rows(),
        "scale": 1.0,
        "silhouette_iou": r.pose.iou,
        "start_silhouette_iou": r.start_iou,
        "shape_refined": r.shape_refined,
        "energy": {
            "silhouette": r.pose.energy,
            "shape_objective_before": r.initial_energy,
            "shape_objective": r.energy,
        },
        "start_view": p.view,
        "iterations": {"pose": r.pose.iterations, "shape": r.iterations},
        "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "width": k.width, "height": k.height},
        "camera_frame_points": ply,
    });
    godeform_core::io::write_atomically(path, serde_json::to_string_pretty(&value)?.as_bytes())?;
    Ok(value)
}

/// `--mcap-in`: deforms on the frames of `topic`, writing every message of the input
/// (all channels copied) with, at each processed frame's time, the deformed cloud and
/// `/tf`, the camera of the template view the network took as primary in the object's
/// frame (child frame: the image's `frame_id`); undecodable frames are reported and skipped.
fn run_recording(
    args: &Args,
    model: &GoDeform,
    template: &PreparedTemplate,
    input: &Path,
    topic: &str,
    out: &Path,
) -> Result<()> {
    if args.every == 0 {
        bail!("--every must be at least 1");
    }
    let mut messages = godeform_core::io::mcap::open(input, |_| true)?;
    let colors = crate::outputs::correspondence_colors(&template.points)?;
    let cams = model.template_cameras()?;
    let (mut frames, mut done, mut skipped, mut copied) = (0usize, 0usize, Vec::new(), 0usize);
    // Created at the first message; dropped unfinished (no file) when no frame came.
    let mut rec: Option<Recording> = None;
    let began = Instant::now();
    for message in &mut messages {
        let rec = match &mut rec {
            Some(r) => r,
            None => rec.insert(Recording::create(out)?),
        };
        rec.copy(&message)?;
        copied += 1;
        if message.channel.topic != topic {
            continue;
        }
        frames += 1;
        if (frames - 1) % args.every != 0 {
            continue;
        }
        let schema = message
            .channel
            .schema
            .as_ref()
            .map_or("", |s| s.name.as_str());
        if !godeform_core::io::frames::supported(schema, &message.channel.message_encoding) {
            bail!(
                "{topic}: messages of schema {schema:?} in {:?} are not camera images godeform reads",
                message.channel.message_encoding
            );
        }
        let frame = match godeform_core::io::frames::decode(
            schema,
            &message.channel.message_encoding,
            &message.data,
        ) {
            Ok(frame) => frame,
            Err(e) => {
                eprintln!(
                    "godeform: skipped the frame at {} ns: {e:#}",
                    message.log_time
                );
                skipped.push(json!({"log_time": message.log_time, "reason": format!("{e:#}")}));
                continue;
            }
        };
        let deformed = model.deform_images(template, &[frame.image], args.steps)?;
        if let Some(d) = deformed.first() {
            rec.points("/godeform/deformed", message.log_time, &d.points, &colors)?;
            let camera = cams
                .get(d.primary_view)
                .context("the primary view is not a template view")?;
            rec.transform(message.log_time, &frame.frame_id, camera)?;
            done += 1;
        }
    }
    let rec = rec.filter(|_| frames > 0);
    let damage = messages.damage().cloned();
    let Some(rec) = rec else {
        let damage =
            damage.map(|(at, reason)| format!(" before its damage at byte {at}: {reason}"));
        bail!(
            "{}: no messages on {topic}{}",
            input.display(),
            damage.unwrap_or_default()
        );
    };
    rec.finish()?;
    if let Some((at, reason)) = &damage {
        eprintln!(
            "godeform: {}: damaged at byte {at} ({reason}); the {frames} frames before it were used, the rest of the file is lost",
            input.display()
        );
    }
    let seconds = began.elapsed().as_secs_f64();
    match args.format {
        Format::Json => outln!(
            "{}",
            json!({
                "out": out, "frames": frames, "deformed": done, "skipped": skipped, "seconds": seconds,
                "copied": copied,
                "damage": damage.as_ref().map(|(at, reason)| json!({"byte": at, "reason": reason})),
            })
        ),
        Format::Text => outln!(
            "{frames} frames on {topic}: {done} deformed, {} skipped, in {seconds:.2} s; wrote {} (every one of the input's {copied} messages copied)",
            skipped.len(),
            out.display()
        ),
    }
    Ok(())
}

/// Runs the command.
/// Prints each image's result and the run's totals (text or one JSON object), and with
/// --profile the time and FLOPs of each stage.
/// What `run` checked and decided before the network runs.
/// The template's surface for --mesh-out (--template-mesh, a shape folder's mesh.ply,
/// or the template mesh itself) bound to the template's N points.
fn bind_surface(args: &Args, many: bool, template: &PreparedTemplate) -> Result<BoundMesh> {
    if let Some(out) = args.mesh_out.as_ref().filter(|_| !many) {
        let ext = out
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or("")
            .to_lowercase();
        if !MESH_OUTPUT_EXTENSIONS.contains(&ext.as_str()) {
            bail!(
                "--mesh-out {}: cannot write a mesh as `{ext}` (expected .{})",
                out.display(),
                MESH_OUTPUT_EXTENSIONS.join(", .")
            );
        }
    }
    let path = match &args.template_mesh {
        Some(p) => p.clone(),
        None if args.template.is_dir() => args.template.join("mesh.ply"),
        None => args.template.clone(),
    };
    let none = || {
        anyhow::anyhow!(
            "--mesh-out needs the template's surface, and {} has no faces: give the mesh its points were sampled from with --template-mesh",
            path.display()
        )
    };
    if path.extension().is_some_and(|e| e == "safetensors") {
        return Err(none());
    }
    let mesh = read_mesh(&path)?;
    if mesh.faces.is_empty() {
        return Err(none());
    }
    BoundMesh::bind(&mesh, &template.points, MeshDeformOptions::default())
        .with_context(|| format!("the template mesh {}", path.display()))
}

struct Plan {
    images: Vec<PathBuf>,
    /// One per image, or none.
    masks: Vec<MaskArg>,
    /// `--mask-fill`, or the training renders' fill.
    fill: f32,
    /// One per image, or none.
    depths: Vec<(Image<f32>, Camera)>,
    /// Whether there are several images (outputs are folders then).
    many: bool,
    /// `--out`, or its default.
    out_base: PathBuf,
    /// Each image's output name.
    names: Vec<String>,
    /// With --mesh-out, the template's surface bound to its points.
    surface: Option<BoundMesh>,
}

impl Plan {
    /// The images and what goes with them, every count and setting checked.
    fn new(args: &Args) -> Result<Plan> {
        let images = image_list(args)?;
        if args.batch == 0 {
            bail!("--batch must be at least 1");
        }
        let mut masks: Vec<MaskArg> = paths(&args.masks, args.masks_from.as_deref())?
            .into_iter()
            .map(MaskArg::from)
            .collect();
        if let [one @ (MaskArg::Auto | MaskArg::Nothing)] = masks.as_slice() {
            masks = vec![one.clone(); images.len()];
        }
        if !masks.is_empty() && masks.len() != images.len() {
            bail!(
                "{} masks for {} target images: give one mask per image, in the same order",
                masks.len(),
                images.len()
            );
        }
        let depths = depth_inputs(args, images.len())?;
        let many = images.len() > 1;
        let out_base = args
            .out
            .clone()
            .unwrap_or_else(|| PathBuf::from(if many { "deformed" } else { "deformed.ply" }));
        check_destinations(args, &out_base, many)?;
        Ok(Plan {
            surface: None,
            names: output_names(&images),
            fill: args.mask_fill.unwrap_or(TRAINING_FILL),
            images,
            masks,
            depths,
            many,
            out_base,
        })
    }
}

/// Image `index` of the plan after the network: refined against its depth (`--depth`),
/// posed and refined against its mask (`--pose-out`), and written (PLY, and the panel,
/// turntable and recording asked for).
#[allow(clippy::too_many_arguments)]
fn finish(
    args: &Args,
    plan: &Plan,
    template: &PreparedTemplate,
    cams: &[Camera],
    index: usize,
    path: &Path,
    target: &Target,
    result: &godeform_model::Deformation,
    files: &mut Vec<PathBuf>,
) -> Result<DeformedImage> {
    let name = &plan.names[index];
    let (mut deformed, primary) = (&result.points, result.primary_view);
    let mut refinement = None;
    let refined;
    if let Some((depth, camera)) = plan.depths.get(index) {
        let r = refine_with_depth(
            &template.points,
            deformed,
            depth,
            camera,
            args.refine.options(),
        )
        .with_context(|| format!("refining against {}", args.depths[index].display()))?;
        refinement = Some(json!({
            "energy_before": r.initial_energy, "energy": r.energy,
            "one_sided_chamfer": r.chamfer, "iterations": r.iterations,
        }));
        refined = r.points;
        deformed = &refined;
    }
    // The mask the image was seen through, else (a render) its pixels unlike the border.
    let rendered;
    let mask = match &target.mask {
        Some(m) => Some(&m.mask),
        None if args.pose_out.is_some() || args.mask_out.is_some() => {
            rendered =
                background_mask(&target.image).with_context(|| path.display().to_string())?;
            Some(&rendered)
        }
        None => None,
    };
    if let (Some(at), Some(mask)) = (&args.mask_out, mask) {
        let at = output(at, plan.many, name, "png")?;
        write_mask(&at, mask)?;
        files.push(at);
    }
    let (mut posed, mut pose) = (None, None);
    if let (Some(pose_out), Some(mask)) = (&args.pose_out, mask) {
        let p = pose_from_mask(
            args,
            index,
            path,
            mask,
            deformed,
            &result.view_ranking,
            cams,
        )?;
        let at = output(pose_out, plan.many, name, "json")?;
        let written = write_pose(&at, template, &p)?;
        files.extend([at.clone(), at.with_extension("camera.ply")]);
        pose = Some(json!({"file": at, "pose": written}));
        posed = Some(p);
    }
    let refined_points;
    if let Some(p) = &posed {
        refined_points = p.refinement.points.clone();
        deformed = &refined_points;
    }
    let out = output(&plan.out_base, plan.many, name, "ply")?;
    write_deformation_ply(
        &out,
        &template.points,
        deformed,
        Some(&template.source_index),
    )?;
    files.push(out.clone());
    let mut mesh = None;
    if let (Some(surface), Some(at)) = (&plan.surface, &args.mesh_out) {
        let deformed_mesh = deformed_surface(surface, &template.points, deformed)?;
        let ext = at.extension().and_then(|e| e.to_str()).unwrap_or("ply");
        let at = output(at, plan.many, name, if plan.many { "ply" } else { ext })?;
        write_mesh(&at, &deformed_mesh)?;
        files.push(at.clone());
        mesh = Some((at, deformed_mesh));
    }
    // Drawn from the estimated pose over the input image, else from the primary
    // template view next to the image.
    // The mask's outline drawn over the image: at the pose over the image as given,
    // else over what the network saw (the mask isolated with it).
    let (camera, shown) = match &posed {
        Some(p) => {
            let camera = display_camera(&p.camera);
            let k = camera.intrinsics;
            let outlined = match mask {
                Some(m) => with_outline(&target.image, m),
                None => target.image.clone(),
            };
            (camera, resized(&outlined, k.width, k.height))
        }
        None => {
            let camera = display_camera(&cams[primary]);
            let k = camera.intrinsics;
            let outlined = match &target.mask {
                Some(m) => with_outline(&target.input, &isolated_mask(&m.mask, plan.fill)?),
                None => target.input.clone(),
            };
            (camera, resized(&outlined, k.width, k.height))
        }
    };
    let d = Deformation {
        template: &template.points,
        deformed,
        camera: &camera,
        image: Some(&shown),
        truth: None,
        overlay: posed.is_some(),
        mesh: mesh.as_ref().map(|m| &m.1),
    };
    if let Some(p) = &args.render {
        let at = output(p, plan.many, name, "png")?;
        write_panel(&at, &d)?;
        files.push(at);
    }
    if let Some(p) = &args.turntable {
        let at = output(p, plan.many, name, "png")?;
        write_turntable(&at, &template.points, deformed)?;
        files.push(at);
    }
    if let Some(p) = &args.mcap {
        let at = output(p, plan.many, name, "mcap")?;
        write_mcap(&at, &d)?;
        files.push(at);
    }
    Ok(DeformedImage {
        image: path.to_owned(),
        out,
        mesh: mesh.map(|m| m.0),
        files: files.clone(),
        primary_view: primary,
        refinement,
        pose,
    })
}

pub fn run(args: &Args) -> Result<()> {
    if let (Some(input), Some(topic), Some(out)) = (&args.mcap_in, &args.topic, &args.out_mcap) {
        let (model, _) = args.model.load(args.profile)?;
        let template = model.load_prepared(&args.template)?;
        return run_recording(args, &model, &template, input, topic, out);
    }
    let mut plan = Plan::new(args)?;
    let (model, profiler) = args.model.load(args.profile)?;
    let start = Instant::now();
    let template = model.load_prepared(&args.template)?;
    if args.mesh_out.is_some() {
        plan.surface = Some(bind_surface(args, plan.many, &template)?);
    }
    let images = &plan.images;
    let prepared_in = start.elapsed().as_secs_f64();
    let cams: Vec<Camera> = model.template_cameras()?;
    let bar = crate::progress_bar(
        images.len() as u64,
        "deforming {bar:40} {pos}/{len} images, {eta} left",
    );
    let finder = MaskFinder::new(args.mask_model.clone(), model.shared_backend(), args.region);
    let mut done = Vec::new();
    // The files written for the image being finished.
    let mut partial = Vec::new();
    let began = Instant::now();
    let outcome = (|| -> Result<()> {
        for (c, chunk) in images.chunks(args.batch).enumerate() {
            if let Some(p) = &profiler {
                p.start()?;
            }
            let first = c * args.batch;
            let loaded: Vec<Target> = chunk
                .iter()
                .enumerate()
                .map(|(i, p)| target_image(p, plan.masks.get(first + i), plan.fill, &finder))
                .collect::<Result<_>>()?;
            let inputs: Vec<Image<[u8; 3]>> = loaded.iter().map(|t| t.input.clone()).collect();
            let results = model.deform_images(&template, &inputs, args.steps)?;
            for (i, ((path, target), result)) in chunk.iter().zip(&loaded).zip(&results).enumerate()
            {
                let index = first + i;
                let image = finish(
                    args,
                    &plan,
                    &template,
                    &cams,
                    index,
                    path,
                    target,
                    result,
                    &mut partial,
                )?;
                done.push(image);
                partial.clear();
                bar.inc(1);
            }
        }
        Ok(())
    })();
    outcome.map_err(|e| stopped_after(e, &done, &partial))?;
    bar.finish_and_clear();
    let seconds = began.elapsed().as_secs_f64();
    let stages: Vec<_> = profiler.map(|p| p.take()).unwrap_or_default();
    report::print_deform_summary(
        args.format,
        &DeformRun {
            device: model.backend().name(),
            steps: args.steps,
            trained_steps: model.trained_steps(),
            template_seconds: prepared_in,
            seconds,
            images: &done,
            stages: &stages,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn output_names_stay_apart_when_file_names_repeat() {
        let p = |s: &str| PathBuf::from(s);
        assert_eq!(output_names(&[p("a/x.png"), p("a/y.png")]), ["x", "y"]);
        assert_eq!(
            output_names(&[p("chair/rgb.png"), p("table/rgb.png")]),
            ["chair_rgb", "table_rgb"]
        );
        assert_eq!(
            output_names(&[p("a/v/rgb.png"), p("b/v/rgb.png"), p("c.png")]),
            ["0000_rgb", "0001_rgb", "0002_c"]
        );
    }
}
