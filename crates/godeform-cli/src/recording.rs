//! MCAP recordings for Foxglove: images, camera calibrations and poses, and point
//! clouds as Foxglove's well-known messages (`foxglove.RawImage`,
//! `foxglove.CameraCalibration`, `foxglove.FrameTransform`, `foxglove.PointCloud`),
//! JSON-encoded with JSON schemas, byte fields in base64. Point clouds live in the
//! frame `object` (the canonical frame); the camera in the frame `camera`.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use base64::Engine;
use godeform_core::Vec3;
use godeform_core::render::Image;
use godeform_core::render::camera::Camera;
use serde_json::{Value, json};

/// The frame of the canonical object coordinates.
pub const OBJECT_FRAME: &str = "object";
/// The frame of the camera (OpenCV axes).
pub const CAMERA_FRAME: &str = "camera";

/// An MCAP file being written; [`Recording::finish`] completes it.
pub struct Recording {
    path: PathBuf,
    /// The file written until [`Recording::finish`] renames it to `path`.
    partial: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    schemas: HashMap<&'static str, u16>,
    channels: HashMap<String, (u16, u32)>,
}

/// Now, in nanoseconds since the Unix epoch: the log time of a recording of one
/// image (a recording of a recording keeps its frames' times).
pub fn wall_clock_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

fn time(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

fn base64(bytes: &[u8]) -> String {
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

/// The JSON schema of a Foxglove message (the fields godeform writes).
fn schema(name: &str) -> Value {
    let time = json!({"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}});
    let vector = json!({"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}});
    let quaternion = json!({"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}, "w": {"type": "number"}}});
    let bytes = json!({"type": "string", "contentEncoding": "base64"});
    let numbers = json!({"type": "array", "items": {"type": "number"}});
    let properties = match name {
        "foxglove.RawImage" => json!({
            "timestamp": time, "frame_id": {"type": "string"},
            "width": {"type": "integer"}, "height": {"type": "integer"},
            "encoding": {"type": "string"}, "step": {"type": "integer"}, "data": bytes,
        }),
        "foxglove.CameraCalibration" => json!({
            "timestamp": time, "frame_id": {"type": "string"},
            "width": {"type": "integer"}, "height": {"type": "integer"},
            "distortion_model": {"type": "string"},
            "D": numbers, "K": numbers, "R": numbers, "P": numbers,
        }),
        "foxglove.FrameTransform" => json!({
            "timestamp": time, "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"}, "translation": vector, "rotation": quaternion,
        }),
        "foxglove.SceneUpdate" => json!({
            "deletions": {"type": "array", "items": {"type": "object"}},
            "entities": {"type": "array", "items": {"type": "object", "properties": {
                "timestamp": time, "frame_id": {"type": "string"}, "id": {"type": "string"},
                "lifetime": time, "frame_locked": {"type": "boolean"},
                "arrows": {"type": "array", "items": {"type": "object", "properties": {
                    "pose": {"type": "object", "properties": {"position": vector, "orientation": quaternion}},
                    "shaft_length": {"type": "number"}, "shaft_diameter": {"type": "number"},
                    "head_length": {"type": "number"}, "head_diameter": {"type": "number"},
                    "color": {"type": "object", "properties": {"r": {"type": "number"}, "g": {"type": "number"}, "b": {"type": "number"}, "a": {"type": "number"}}},
                }}},
            }}},
        }),
        _ => json!({
            "timestamp": time, "frame_id": {"type": "string"},
            "pose": {"type": "object", "properties": {"position": vector, "orientation": quaternion}},
            "point_stride": {"type": "integer"},
            "fields": {"type": "array", "items": {"type": "object", "properties": {
                "name": {"type": "string"}, "offset": {"type": "integer"}, "type": {"type": "integer"}}}},
            "data": bytes,
        }),
    };
    json!({"title": name, "type": "object", "properties": properties})
}

impl Recording {
    /// Starts the MCAP file at `path`: written into its partial file
    /// (`godeform_core::io::partial_path`) and renamed into place by [`Recording::finish`],
    /// so a failed run leaves no truncated recording.
    pub fn create(path: &Path) -> Result<Recording> {
        let partial = godeform_core::io::partial_path(path);
        let file = File::create(&partial)
            .with_context(|| format!("{}: cannot create", partial.display()))?;
        let writer = mcap::Writer::new(BufWriter::new(file))
            .with_context(|| format!("{}: cannot start the MCAP file", path.display()))?;
        Ok(Recording {
            path: path.to_owned(),
            partial,
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
        })
    }

    fn write(
        &mut self,
        topic: &str,
        schema_name: &'static str,
        ns: u64,
        message: Value,
    ) -> Result<()> {
        let context = || format!("{}: cannot write {topic}", self.path.display());
        let schema_id = match self.schemas.get(schema_name) {
            Some(&id) => id,
            None => {
                let data = serde_json::to_vec(&schema(schema_name))?;
                let id = self
                    .writer
                    .add_schema(schema_name, "jsonschema", &data)
                    .with_context(context)?;
                self.schemas.insert(schema_name, id);
                id
            }
        };
        let (channel_id, sequence) = match self.channels.get(topic) {
            Some(&c) => c,
            None => {
                let id = self
                    .writer
                    .add_channel(schema_id, topic, "json", &BTreeMap::new())
                    .with_context(context)?;
                (id, 0)
            }
        };
        self.emit(
            topic,
            (channel_id, sequence),
            (ns, ns),
            &serde_json::to_vec(&message)?,
        )
    }

    /// Writes `data` on channel `(id, sequence)` of `topic` at `(log, publish)` times.
    fn emit(
        &mut self,
        topic: &str,
        (channel_id, sequence): (u16, u32),
        (log_time, publish_time): (u64, u64),
        data: &[u8],
    ) -> Result<()> {
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence,
            log_time,
            publish_time,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .with_context(|| format!("{}: cannot write {topic}", self.path.display()))?;
        self.channels
            .insert(topic.to_owned(), (channel_id, sequence + 1));
        Ok(())
    }

    /// A message of another recording, on a channel like its own (same topic, schema
    /// and encodings), at its log and publish times.
    pub fn copy(&mut self, message: &godeform_core::io::mcap::Message) -> Result<()> {
        let topic = message.channel.topic.clone();
        let context = || format!("{}: cannot copy {topic}", self.path.display());
        let channel_id = match self.channels.get(&topic) {
            Some(&(id, _)) => id,
            None => {
                let schema_id = match &message.channel.schema {
                    Some(s) => self
                        .writer
                        .add_schema(&s.name, &s.encoding, &s.data)
                        .with_context(context)?,
                    None => 0,
                };
                self.writer
                    .add_channel(
                        schema_id,
                        &topic,
                        &message.channel.message_encoding,
                        &message.channel.metadata,
                    )
                    .with_context(context)?
            }
        };
        // The input's own sequence numbers are kept.
        self.emit(
            &topic,
            (channel_id, message.sequence),
            (message.log_time, message.publish_time),
            &message.data,
        )
    }

    /// An RGB image on `topic`, in the camera frame, at `ns` nanoseconds.
    pub fn image(&mut self, topic: &str, ns: u64, image: &Image<[u8; 3]>) -> Result<()> {
        let data: Vec<u8> = image.pixels.iter().flatten().copied().collect();
        self.write(
            topic,
            "foxglove.RawImage",
            ns,
            json!({
                "timestamp": time(ns), "frame_id": CAMERA_FRAME,
                "width": image.width, "height": image.height,
                "encoding": "rgb8", "step": 3 * image.width, "data": base64(&data),
            }),
        )
    }

    /// The camera: its calibration on `topic` and its pose (object from camera) on `/tf`.
    /// Foxglove (like ROS) puts pixel centres at integers, godeform at `i + 0.5`.
    pub fn camera(&mut self, topic: &str, ns: u64, camera: &Camera) -> Result<()> {
        let k = camera.intrinsics;
        let (cx, cy) = (k.cx as f64 - 0.5, k.cy as f64 - 0.5);
        let (fx, fy) = (k.fx as f64, k.fy as f64);
        self.write(
            topic,
            "foxglove.CameraCalibration",
            ns,
            json!({
                "timestamp": time(ns), "frame_id": CAMERA_FRAME,
                "width": k.width, "height": k.height, "distortion_model": "plumb_bob",
                "D": [0.0, 0.0, 0.0, 0.0, 0.0],
                "K": [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
                "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                "P": [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
            }),
        )?;
        self.transform(ns, CAMERA_FRAME, camera)
    }

    /// `camera`'s pose in the object's frame on `/tf`: the transform from the object
    /// frame (parent) to the camera frame `frame` (child; [`CAMERA_FRAME`] when empty).
    pub fn transform(&mut self, ns: u64, frame: &str, camera: &Camera) -> Result<()> {
        let pose = camera.world_from_camera;
        let q = glam::Quat::from_mat3(&pose.rotation);
        let t = pose.translation;
        let child = if frame.is_empty() {
            CAMERA_FRAME
        } else {
            frame
        };
        self.write(
            "/tf",
            "foxglove.FrameTransform",
            ns,
            json!({
                "timestamp": time(ns), "parent_frame_id": OBJECT_FRAME,
                "child_frame_id": child,
                "translation": {"x": t.x, "y": t.y, "z": t.z},
                "rotation": {"x": q.x, "y": q.y, "z": q.z, "w": q.w},
            }),
        )
    }

    /// A point cloud on `topic` in the object frame, one colour per point: fields
    /// x, y, z (float32) and red, green, blue, alpha (uint8), 16 bytes per point.
    pub fn points(
        &mut self,
        topic: &str,
        ns: u64,
        points: &[Vec3],
        colors: &[[u8; 3]],
    ) -> Result<()> {
        let mut data = Vec::with_capacity(16 * points.len());
        for (p, c) in points.iter().zip(colors) {
            for v in [p.x, p.y, p.z] {
                data.extend_from_slice(&v.to_le_bytes());
            }
            data.extend_from_slice(&[c[0], c[1], c[2], 255]);
        }
        // Foxglove's numeric types: 1 = UINT8, 7 = FLOAT32.
        let fields: Vec<Value> = [
            ("x", 0, 7),
            ("y", 4, 7),
            ("z", 8, 7),
            ("red", 12, 1),
            ("green", 13, 1),
            ("blue", 14, 1),
            ("alpha", 15, 1),
        ]
        .iter()
        .map(|(name, offset, ty)| json!({"name": name, "offset": offset, "type": ty}))
        .collect();
        self.write(
            topic,
            "foxglove.PointCloud",
            ns,
            json!({
                "timestamp": time(ns), "frame_id": OBJECT_FRAME,
                "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0},
                         "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
                "point_stride": 16, "fields": fields, "data": base64(&data),
            }),
        )
    }

    /// Arrows on `topic` (a `foxglove.SceneUpdate` with one entity) in the object
    /// frame: each `(tip, direction)` drawn `length` long, ending at the tip.
    pub fn arrows(
        &mut self,
        topic: &str,
        ns: u64,
        arrows: &[(Vec3, Vec3)],
        length: f32,
        color: [u8; 3],
    ) -> Result<()> {
        let [r, g, b] = color.map(|c| c as f32 / 255.0);
        let primitives: Vec<Value> = arrows
            .iter()
            .map(|&(tip, dir)| {
                let dir = dir.normalize_or(Vec3::X);
                let start = tip - length * dir;
                // Foxglove arrows point along their pose's +x axis.
                let q = glam::Quat::from_rotation_arc(Vec3::X, dir);
                json!({
                    "pose": {"position": {"x": start.x, "y": start.y, "z": start.z},
                             "orientation": {"x": q.x, "y": q.y, "z": q.z, "w": q.w}},
                    "shaft_length": 0.75 * length, "shaft_diameter": 0.08 * length,
                    "head_length": 0.25 * length, "head_diameter": 0.2 * length,
                    "color": {"r": r, "g": g, "b": b, "a": 1.0},
                })
            })
            .collect();
        self.write(
            topic,
            "foxglove.SceneUpdate",
            ns,
            json!({
                "deletions": [],
                "entities": [{
                    "timestamp": time(ns), "frame_id": OBJECT_FRAME, "id": topic,
                    "lifetime": time(0), "frame_locked": true, "metadata": [],
                    "arrows": primitives, "cubes": [], "spheres": [], "cylinders": [],
                    "lines": [], "triangles": [], "texts": [], "models": [],
                }],
            }),
        )
    }

    /// Writes the summary and closes the file; a recording dropped unfinished leaves no
    /// file (its partial file is removed).
    pub fn finish(mut self) -> Result<()> {
        self.writer
            .finish()
            .with_context(|| format!("{}: cannot finish the MCAP file", self.path.display()))?;
        std::fs::rename(&self.partial, &self.path).with_context(|| {
            format!(
                "{}: cannot move the finished recording into place",
                self.path.display()
            )
        })?;
        Ok(())
    }
}

impl Drop for Recording {
    /// Removes the partial file of a recording that was not finished (after
    /// [`Recording::finish`] it is gone already).
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.partial);
    }
}
