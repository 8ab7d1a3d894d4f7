//! The bad-input table of docs/RELIABILITY.md: one row per input class (missing,
//! damaged, huge, NaN/Inf, empty, wrong dtype/shape/order, wrong type in JSON, hostile
//! sizes) for each reader, through each command that takes such a file. Every row must
//! end with exit code 2, a message naming the file and the problem, no panic, within
//! 60 s and under 1 GiB of peak resident memory (measured by `wait4` on the process).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use godeform_core::Vec3;
use godeform_core::geometry::cloud::{PointCloud, Scalars};
use godeform_core::io::npy::{NpyArray, NpyData, encode_npy};
use godeform_core::io::ply::{Encoding, write_ply_cloud};

const TIME_LIMIT: Duration = Duration::from_secs(60);
const MEMORY_LIMIT_KIB: i64 = 1 << 20;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// How a run ended: exit code, stderr, seconds, peak resident memory in KiB.
struct Ended {
    code: Option<i32>,
    stderr: String,
    seconds: f64,
    max_rss_kib: i64,
}

/// Runs the binary with `args`, killing it after [`TIME_LIMIT`]. The child is reaped by
/// `wait4`, which also gives its peak memory, rather than by `Child::wait`.
#[allow(clippy::zombie_processes)]
fn run_bounded(args: &[String]) -> Ended {
    let began = Instant::now();
    let mut child = Command::new(env!("CARGO_BIN_EXE_godeform"))
        .args(args)
        .current_dir(root())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the godeform binary runs");
    let mut stderr_pipe = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut stderr_pipe, &mut s).ok();
        s
    });
    let pid = child.id() as libc::pid_t;
    let (mut status, mut usage) = (0, unsafe { std::mem::zeroed::<libc::rusage>() });
    loop {
        // SAFETY: waits for our own child; `status` and `usage` are valid out-pointers.
        let r = unsafe { libc::wait4(pid, &mut status, libc::WNOHANG, &mut usage) };
        if r == pid {
            break;
        }
        assert!(r == 0, "wait4: {}", std::io::Error::last_os_error());
        if began.elapsed() > TIME_LIMIT {
            child.kill().ok();
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let code = libc::WIFEXITED(status).then(|| libc::WEXITSTATUS(status));
    Ended {
        code,
        stderr: reader.join().unwrap(),
        seconds: began.elapsed().as_secs_f64(),
        max_rss_kib: usage.ru_maxrss,
    }
}

/// One row: the class, the file's name and bytes (`None`: the file is not created, or
/// for `Dir` a folder of that name is), the command with `@` for the file, and the words
/// the message must hold besides the file's name.
struct Row {
    class: &'static str,
    name: &'static str,
    file: File,
    args: &'static str,
    expect: &'static [&'static str],
}

enum File {
    Bytes(Vec<u8>),
    Missing,
    Dir,
}

fn ascii_ply(body: &str, vertices: usize, faces: Option<usize>) -> Vec<u8> {
    let mut s = format!(
        "ply\nformat ascii 1.0\nelement vertex {vertices}\nproperty float x\nproperty float y\nproperty float z\n"
    );
    if let Some(f) = faces {
        s += &format!("element face {f}\nproperty list uchar int vertex_indices\n");
    }
    (s + "end_header\n" + body).into_bytes()
}

fn npy(shape: Vec<usize>, data: NpyData) -> Vec<u8> {
    encode_npy(&NpyArray::new(shape, data).unwrap()).unwrap()
}

/// An NPY file with a hand-written header (for dtypes and shapes the writer refuses).
fn npy_header(header: &str, body: &[u8]) -> Vec<u8> {
    let mut h = header.to_owned();
    while !(10 + h.len() + 1).is_multiple_of(64) {
        h.push(' ');
    }
    h.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(h.len() as u16).to_le_bytes());
    out.extend_from_slice(h.as_bytes());
    out.extend_from_slice(body);
    out
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in bytes {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

/// A PNG declaring `w x h` RGB: its IHDR, an IDAT of a few zlib bytes, and IEND.
fn png_declaring(w: u32, h: u32) -> Vec<u8> {
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&w.to_be_bytes());
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    for (kind, data) in [
        (&b"IHDR"[..], &ihdr[..]),
        (b"IDAT", &[0x78, 0x9C, 0x03, 0, 0, 0, 0, 1]),
        (b"IEND", &[]),
    ] {
        out.extend_from_slice(&(data.len() as u32).to_be_bytes());
        let chunk = [kind, data].concat();
        out.extend_from_slice(&chunk);
        out.extend_from_slice(&crc32(&chunk).to_be_bytes());
    }
    out
}

/// A JPEG start and a baseline SOF declaring `w x h`, then the end marker.
fn jpeg_declaring(w: u16, h: u16) -> Vec<u8> {
    let mut out = vec![0xFF, 0xD8, 0xFF, 0xC0, 0, 11, 8];
    out.extend_from_slice(&h.to_be_bytes());
    out.extend_from_slice(&w.to_be_bytes());
    out.extend_from_slice(&[1, 1, 0x11, 0, 0xFF, 0xD9]);
    out
}

fn safetensors(header: &str, body: &[u8]) -> Vec<u8> {
    let mut out = (header.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(body);
    out
}

fn grasp(text: &str) -> Vec<u8> {
    text.as_bytes().to_vec()
}

const TEMPLATE: &str = "assets/templates/chair/chair_0000";
const IMAGE: &str = "assets/examples/chair/rgb.png";

fn rows() -> Vec<Row> {
    use File::*;
    let valid_png = std::fs::read(root().join(IMAGE)).unwrap();
    let camera = std::fs::read_to_string(root().join("assets/examples/chair/camera.json")).unwrap();
    let contact = r#"{"position": [0.5, 0, 0], "normal": [-1, 0, 0]}"#;
    let r = |class, name, file, args, expect| Row {
        class,
        name,
        file,
        args,
        expect,
    };
    vec![
        // Meshes and clouds (PLY, OBJ, NPY), through `metrics`.
        r(
            "missing",
            "missing.ply",
            Missing,
            "metrics @ TARGET",
            &["No such file"],
        ),
        r(
            "a folder",
            "folder.ply",
            Dir,
            "metrics @ TARGET",
            &["folder"],
        ),
        r(
            "empty file",
            "empty.ply",
            Bytes(Vec::new()),
            "metrics @ TARGET",
            &["PLY"],
        ),
        r(
            "damaged",
            "cut.ply",
            Bytes(ascii_ply("0 0 0\n1 1", 2, None)),
            "metrics @ TARGET",
            &["vertex 1"],
        ),
        r(
            "hostile size",
            "count.ply",
            Bytes(ascii_ply("0 0 0\n", u32::MAX as usize, None)),
            "metrics @ TARGET",
            &["vertex 1"],
        ),
        r(
            "NaN",
            "nan.ply",
            Bytes(ascii_ply("0 0 0\nnan 1 0\n", 2, None)),
            "metrics @ TARGET",
            &["finite"],
        ),
        r(
            "Inf",
            "inf.ply",
            Bytes(ascii_ply("0 0 0\n1 inf 0\n", 2, None)),
            "metrics @ TARGET",
            &["finite"],
        ),
        r(
            "hostile index",
            "index.ply",
            Bytes(ascii_ply("0 0 0\n1 0 0\n0 1 0\n3 0 1 99\n", 3, Some(1))),
            "metrics @ TARGET",
            &["99", "out of range"],
        ),
        r(
            "empty cloud",
            "none.ply",
            Bytes(ascii_ply("", 0, None)),
            "metrics @ TARGET",
            &["empty"],
        ),
        r(
            "wrong type",
            "type.ply",
            Bytes(
                b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float128 x\nend_header\n0\n"
                    .to_vec(),
            ),
            "metrics @ TARGET",
            &["float128"],
        ),
        r(
            "damaged",
            "short.obj",
            Bytes(b"v 0 0 0\nv 1 0\nv 0 1 0\nf 1 2 3\n".to_vec()),
            "metrics @ TARGET",
            &["line 2"],
        ),
        r(
            "NaN",
            "nan.obj",
            Bytes(b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n".to_vec()),
            "metrics @ TARGET",
            &["finite"],
        ),
        r(
            "hostile index",
            "index.obj",
            Bytes(b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99\n".to_vec()),
            "metrics @ TARGET",
            &["99"],
        ),
        r(
            "wrong shape",
            "shape.npy",
            Bytes(npy(vec![4, 2], NpyData::F32(vec![0.0; 8]))),
            "metrics @ TARGET",
            &["(N, 3)"],
        ),
        r(
            "wrong order",
            "order.npy",
            Bytes(npy(vec![3, 5], NpyData::F32(vec![0.0; 15]))),
            "metrics @ TARGET",
            &["(N, 3)"],
        ),
        r(
            "wrong dtype",
            "dtype.npy",
            Bytes(npy_header(
                "{'descr': '<c8', 'fortran_order': False, 'shape': (2, 3), }",
                &[0; 48],
            )),
            "metrics @ TARGET",
            &["<c8"],
        ),
        r(
            "hostile size",
            "huge.npy",
            Bytes(npy_header(
                "{'descr': '<f4', 'fortran_order': False, 'shape': (1000000000000, 3), }",
                &[0; 24],
            )),
            "metrics @ TARGET",
            &["1000000000000"],
        ),
        r(
            "empty cloud",
            "empty.npy",
            Bytes(npy(vec![0, 3], NpyData::F32(Vec::new()))),
            "metrics @ TARGET",
            &["empty"],
        ),
        r(
            "Inf",
            "inf.npy",
            Bytes(npy(vec![1, 3], NpyData::F32(vec![0.0, f32::INFINITY, 0.0]))),
            "metrics @ TARGET",
            &["finite"],
        ),
        // STL, OFF, AC3D and glTF, through `metrics`.
        r(
            "damaged",
            "cut.stl",
            Bytes([vec![0u8; 80], 5u32.to_le_bytes().to_vec(), vec![0u8; 100]].concat()),
            "metrics @ TARGET",
            &["declares 5 triangles"],
        ),
        r(
            "hostile size",
            "count.stl",
            Bytes([vec![0u8; 80], u32::MAX.to_le_bytes().to_vec()].concat()),
            "metrics @ TARGET",
            &["declares 4294967295 triangles"],
        ),
        r(
            "a folder",
            "folder.stl",
            Dir,
            "metrics @ TARGET",
            &["not a regular file"],
        ),
        r(
            "hostile index",
            "index.off",
            Bytes(b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 99\n".to_vec()),
            "metrics @ TARGET",
            &["line 6", "99"],
        ),
        r(
            "hostile size",
            "count.off",
            Bytes(b"OFF\n18446744073709551615 1 0\n0 0 0\n".to_vec()),
            "metrics @ TARGET",
            &["vertex 1 of the 18446744073709551615"],
        ),
        r(
            "NaN",
            "nan.ac",
            Bytes(b"AC3Db\nOBJECT poly\nnumvert 1\nnan 0 0\nkids 0\n".to_vec()),
            "metrics @ TARGET",
            &["line 4", "finite"],
        ),
        r(
            "damaged",
            "cut.ac",
            Bytes(b"AC3Db\nOBJECT world\nkids 1\nOBJECT poly\nnumvert 3\n0 0 0\n".to_vec()),
            "metrics @ TARGET",
            &["line 6", "vertex 1 of 3"],
        ),
        r(
            "damaged",
            "cut.glb",
            Bytes(b"glTF\x02\x00\x00\x00\xff\xff\x00\x00".to_vec()),
            "metrics @ TARGET",
            &["glTF"],
        ),
        r(
            "outside path",
            "outside.gltf",
            Bytes(
                br#"{"asset":{"version":"2.0"},"buffers":[{"byteLength":36,"uri":"../../etc/passwd"}]}"#
                    .to_vec(),
            ),
            "metrics @ TARGET",
            &["buffer 0", ".."],
        ),
        // A splits file, through `dataset import` (read before the meshes).
        r(
            "wrong type in JSON",
            "splits.json",
            Bytes(br#"{"chair/x": 3}"#.to_vec()),
            "dataset import assets/templates OUT --splits @",
            &["splits JSON", "chair/x"],
        ),
        r(
            "wrong value in JSON",
            "roles.json",
            Bytes(br#"{"chair/x": "held-out"}"#.to_vec()),
            "dataset import assets/templates OUT --splits @",
            &["splits JSON", "chair/x", "held-out"],
        ),
        // Templates, through `deform`: no shape, or not in the canonical frame.
        r(
            "degenerate template",
            "point.ply",
            Bytes(ascii_ply(&"0.1 0.2 0.3\n".repeat(1100), 1100, None)),
            "deform --device cpu --template @ --image IMAGE",
            &["all its points coincide"],
        ),
        r(
            "template in millimetres",
            "millimetres.ply",
            Bytes(ascii_ply(
                &(0..1100)
                    .map(|i| format!("{} {} {}\n", i % 400, (i * 7) % 300, (i * 13) % 200))
                    .collect::<String>(),
                1100,
                None,
            )),
            "deform --device cpu --template @ --image IMAGE",
            &["bounding-box diagonal is", "canonical frame"],
        ),
        // Images, through `deform`.
        r(
            "empty file",
            "empty.png",
            Bytes(Vec::new()),
            "deform --device cpu --template TEMPLATE --image @",
            &["not a PNG, JPEG, WebP, TIFF or BMP"],
        ),
        r(
            "damaged",
            "cut.png",
            Bytes(valid_png[..valid_png.len() / 2].to_vec()),
            "deform --device cpu --template TEMPLATE --image @",
            &["PNG"],
        ),
        r(
            "huge",
            "bomb.png",
            Bytes(png_declaring(100_000, 100_000)),
            "deform --device cpu --template TEMPLATE --image @",
            &["100000 x 100000"],
        ),
        r(
            "huge",
            "bomb.jpg",
            Bytes(jpeg_declaring(65_500, 65_500)),
            "deform --device cpu --template TEMPLATE --image @",
            &["65500 x 65500"],
        ),
        r(
            "damaged",
            "cut.jpg",
            Bytes(vec![0xFF, 0xD8, 0xFF, 0xE0, 0, 16, b'J']),
            "deform --device cpu --template TEMPLATE --image @",
            &["JPEG", "truncated"],
        ),
        r(
            "wrong type",
            "text.png",
            Bytes(b"just some text".to_vec()),
            "deform --device cpu --template TEMPLATE --image @",
            &["not a PNG, JPEG, WebP, TIFF or BMP"],
        ),
        r(
            "wrong dtype",
            "depth8.png",
            Bytes(valid_png.clone()),
            "deform --device cpu --template TEMPLATE --image IMAGE --depth @ --camera CAMERA",
            &["16-bit grey"],
        ),
        // Camera JSON, through `deform --depth`.
        r(
            "wrong type in JSON",
            "type.json",
            Bytes(camera.replacen("175.83856", "\"wide\"", 1).into_bytes()),
            "deform --device cpu --template TEMPLATE --image IMAGE --depth DEPTH --camera @",
            &["fx: invalid type"],
        ),
        r(
            "Inf",
            "inf.json",
            Bytes(camera.replacen("175.83856", "1e400", 1).into_bytes()),
            "deform --device cpu --template TEMPLATE --image IMAGE --depth DEPTH --camera @",
            &["number out of range"],
        ),
        r(
            "missing field",
            "nofx.json",
            Bytes(camera.replacen("\"fx\"", "\"f_x\"", 1).into_bytes()),
            "deform --device cpu --template TEMPLATE --image IMAGE --depth DEPTH --camera @",
            &["fx"],
        ),
        r(
            "damaged",
            "cut.json",
            Bytes(camera.as_bytes()[..camera.len() / 2].to_vec()),
            "deform --device cpu --template TEMPLATE --image IMAGE --depth DEPTH --camera @",
            &["EOF"],
        ),
        // Templates, through `deform` and `template prepare`.
        r(
            "NaN",
            "nan-template.ply",
            Bytes(ascii_ply("0 0 0\nnan 1 0\n", 2, None)),
            "deform --device cpu --template @ --image IMAGE",
            &["finite"],
        ),
        r(
            "empty cloud",
            "empty-template.ply",
            Bytes(ascii_ply("", 0, None)),
            "template prepare @ --device cpu",
            &["empty"],
        ),
        r(
            "missing",
            "gone",
            Missing,
            "deform --device cpu --template @ --image IMAGE",
            &["No such file"],
        ),
        // Network weights and configs, through `deform`.
        r(
            "damaged",
            "cut.safetensors",
            Bytes(safetensors(
                "{\"w\":{\"dtype\":\"F32\",\"shape\":[4],\"data_offsets\":[0,16]}}",
                &[0; 8],
            )),
            "deform --device cpu --template TEMPLATE --image IMAGE --weights @",
            &["safetensors"],
        ),
        r(
            "missing",
            "gone.safetensors",
            Missing,
            "deform --device cpu --template TEMPLATE --image IMAGE --weights @",
            &["No such file"],
        ),
        r(
            "hostile size",
            "size.safetensors",
            Bytes(u64::MAX.to_le_bytes().to_vec()),
            "deform --device cpu --template TEMPLATE --image IMAGE --weights @",
            &["safetensors"],
        ),
        r(
            "wrong dtype",
            "int.safetensors",
            Bytes(safetensors(
                "{\"w\":{\"dtype\":\"I32\",\"shape\":[1],\"data_offsets\":[0,4]}}",
                &[0; 4],
            )),
            "deform --device cpu --template TEMPLATE --image IMAGE --weights @",
            &["I32"],
        ),
        r(
            "wrong type in JSON",
            "config.json",
            Bytes(b"{\"template\": \"many\"}".to_vec()),
            "deform --device cpu --template TEMPLATE --image IMAGE --config @",
            &["template: invalid type"],
        ),
        // Recordings, through `deform --mcap-in`.
        r(
            "wrong type",
            "text.mcap",
            Bytes(b"hello".to_vec()),
            "deform --device cpu --template TEMPLATE --mcap-in @ --topic /camera --out-mcap OUT/o.mcap",
            &["not an MCAP file"],
        ),
        r(
            "hostile size",
            "length.mcap",
            Bytes(
                [
                    &b"\x89MCAP0\r\n\x03"[..],
                    &10u64.to_le_bytes(),
                    &1u16.to_le_bytes(),
                    &u32::MAX.to_le_bytes(),
                    b"abcd",
                ]
                .concat(),
            ),
            "deform --device cpu --template TEMPLATE --mcap-in @ --topic /camera --out-mcap OUT/o.mcap",
            &["4294967295 bytes"],
        ),
        // Grasps, through `grasp`.
        r(
            "wrong type in JSON",
            "type.grasp.json",
            Bytes(grasp(r#"{"friction": "high", "contacts": []}"#)),
            "grasp --grasp @ --template POINTS --deformed DEFORMED",
            &["friction: invalid type"],
        ),
        r(
            "hostile size",
            "friction.grasp.json",
            Bytes(grasp(&format!(
                r#"{{"friction": -1, "contacts": [{contact}]}}"#
            ))),
            "grasp --grasp @ --template POINTS --deformed DEFORMED",
            &["friction -1"],
        ),
        r(
            "empty",
            "none.grasp.json",
            Bytes(grasp(r#"{"friction": 0.5, "contacts": []}"#)),
            "grasp --grasp @ --template POINTS --deformed DEFORMED",
            &["no contacts"],
        ),
        r(
            "NaN",
            "normal.grasp.json",
            Bytes(grasp(
                r#"{"friction": 0.5, "contacts": [{"position": [0, 0, 0], "normal": [0, 0, 0]}]}"#,
            )),
            "grasp --grasp @ --template POINTS --deformed DEFORMED",
            &["contact 0"],
        ),
        // Datasets, through `eval`.
        r(
            "missing",
            "nothing",
            Dir,
            "eval @",
            &["manifest.json", "No such file"],
        ),
    ]
}

#[test]
fn every_bad_input_is_refused_with_exit_2_naming_the_file_in_bounded_time_and_memory() {
    let dir = std::env::temp_dir().join(format!("godeform-bad-inputs-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("out")).unwrap();
    // The valid files the rows refer to.
    let mut rng = godeform_core::rng::Rng::new(3);
    let points: Vec<Vec3> = (0..300)
        .map(|_| {
            Vec3::new(
                rng.normal() as f32,
                rng.normal() as f32,
                rng.normal() as f32,
            )
            .normalize()
                * 0.5
        })
        .collect();
    write_ply_cloud(
        dir.join("points.ply"),
        &PointCloud::from_positions(points.clone()),
        Encoding::Ascii,
    )
    .unwrap();
    let mut deformed = PointCloud::from_positions(points);
    deformed
        .set_property("template_index", Scalars::U32((0..300).collect()))
        .unwrap();
    write_ply_cloud(
        dir.join("deformed.ply"),
        &deformed,
        Encoding::BinaryLittleEndian,
    )
    .unwrap();
    let depth = godeform_core::render::Image {
        width: 128,
        height: 128,
        pixels: vec![1.5f32; 128 * 128],
    };
    godeform_core::io::image::write_depth(dir.join("depth.png"), &depth).unwrap();
    let s = |p: PathBuf| p.to_str().unwrap().to_owned();

    let mut failures = Vec::new();
    let rows = rows();
    for row in &rows {
        let path = dir.join(row.name);
        match &row.file {
            File::Bytes(b) => std::fs::write(&path, b).unwrap(),
            File::Dir => std::fs::create_dir_all(&path).unwrap(),
            File::Missing => {}
        }
        let args: Vec<String> = row
            .args
            .split_whitespace()
            .map(|a| match a {
                "@" => s(path.clone()),
                "TARGET" => "assets/geometry/target.ply".to_owned(),
                "TEMPLATE" => TEMPLATE.to_owned(),
                "IMAGE" => IMAGE.to_owned(),
                "CAMERA" => "assets/examples/chair/camera.json".to_owned(),
                "DEPTH" => s(dir.join("depth.png")),
                "POINTS" => s(dir.join("points.ply")),
                "DEFORMED" => s(dir.join("deformed.ply")),
                other => other.replace("OUT", &s(dir.join("out"))),
            })
            .collect();
        let ended = run_bounded(&args);
        let mut wrong = Vec::new();
        if ended.code != Some(2) {
            wrong.push(format!("exit {:?}", ended.code));
        }
        if !ended.stderr.contains(row.name) {
            wrong.push("the file is not named".to_owned());
        }
        for word in row.expect {
            if !ended.stderr.contains(word) {
                wrong.push(format!("no {word:?} in the message"));
            }
        }
        if ended.stderr.matches("No such file").count() > 1 {
            wrong.push("the cause is said twice".to_owned());
        }
        if ended.stderr.contains("panicked") {
            wrong.push("a panic".to_owned());
        }
        if ended.seconds > TIME_LIMIT.as_secs_f64() {
            wrong.push(format!("{:.0} s", ended.seconds));
        }
        if ended.max_rss_kib > MEMORY_LIMIT_KIB {
            wrong.push(format!("{} MiB", ended.max_rss_kib / 1024));
        }
        if !wrong.is_empty() {
            failures.push(format!(
                "{} ({}): {}\n    godeform {}\n    {}",
                row.class,
                row.name,
                wrong.join(", "),
                args.join(" "),
                ended.stderr.trim()
            ));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} rows failed:\n{}",
        failures.len(),
        rows.len(),
        failures.join("\n")
    );
    // Nothing is written for a refused input.
    assert!(
        std::fs::read_dir(dir.join("out")).unwrap().next().is_none(),
        "an output was left behind"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
