//! MJCF, MuJoCo's XML model format, as far as a hand's kinematics and collision shape
//! need it: `<include>` files, `<compiler>` (angle units, Euler sequence, mesh folder),
//! `<default>` classes with `class` / `childclass`, bodies with their frames, hinge and
//! slide joints with ranges, geoms (sphere, capsule, cylinder, box, ellipsoid, mesh;
//! `fromto` for the elongated ones), sites, fixed tendons and mesh assets (STL, OBJ,
//! PLY; `scale`). Frames follow MuJoCo: `quat` is w x y z; `euler` follows `eulerseq`
//! (lower case: axes that move with the frame, upper case: fixed axes); `axisangle`,
//! `xyaxes` and `zaxis` too. Anything else a hand model could hold that changes its
//! kinematics (ball and free joints, `<frame>`, global coordinates) is refused by name,
//! not dropped.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use glam::{DQuat, DVec3};

use super::{Body, Geom, Hand, Joint, JointKind, Shape, Site, Tendon};
use crate::error::{Error, Result};

/// The largest MJCF file read (an XML hand model is tens of kilobytes).
const XML_LIMIT: u64 = 16 << 20;
/// How deep `<include>` may nest (a cycle ends here with an error).
const INCLUDE_DEPTH: usize = 8;

/// An XML element, owned, with `<include>` expanded and the file and line it came from.
struct Element {
    name: String,
    attrs: Vec<(String, String)>,
    children: Vec<Element>,
    file: PathBuf,
    line: u32,
}

impl Element {
    fn attr(&self, key: &str) -> Option<&str> {
        self.attrs
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }

    /// Where this element is, for messages: `file line N <name ...>`.
    fn at(&self) -> String {
        let label = self
            .attr("name")
            .map_or(String::new(), |n| format!(" name=\"{n}\""));
        format!(
            "{} line {} <{}{label}>",
            self.file.display(),
            self.line,
            self.name
        )
    }

    fn error(&self, reason: impl Into<String>) -> Error {
        Error::invalid(self.at(), reason)
    }
}

/// The largest magnitude of a number in a hand file (metres, radians, scales): a hand
/// beyond it is no hand, and its kinematics would overflow.
const NUMBER_LIMIT: f64 = 1e6;

/// Reads `path` and expands its `<include file="...">` elements (paths relative to
/// the folder of `main`, as MuJoCo resolves them) into the children they hold.
fn load(path: &Path, main: &Path, depth: usize) -> Result<Element> {
    if depth > INCLUDE_DEPTH {
        return Err(Error::invalid(
            path.display().to_string(),
            format!("includes nest deeper than {INCLUDE_DEPTH} (a file that includes itself?)"),
        ));
    }
    let bytes = crate::io::read_checked(path, "MJCF", XML_LIMIT, |_| Ok(()))?;
    let text = String::from_utf8(bytes)
        .map_err(|e| Error::format("MJCF", format!("not UTF-8: {e}")).in_file(path))?;
    parse(&text, path, main, depth)
}

/// Parses `text`, the contents of `path`, expanding its includes as [`load`] does.
fn parse(text: &str, path: &Path, main: &Path, depth: usize) -> Result<Element> {
    if text.len() as u64 > XML_LIMIT {
        return Err(Error::format(
            "MJCF",
            format!(
                "the text has {} bytes, over the {XML_LIMIT}-byte limit of MJCF files",
                text.len()
            ),
        )
        .in_file(path));
    }
    let doc = roxmltree::Document::parse(text)
        .map_err(|e| Error::format("MJCF", e.to_string()).in_file(path))?;
    let root = doc.root_element();
    if root.tag_name().name() != "mujoco" {
        return Err(Error::format(
            "MJCF",
            format!(
                "the root element is <{}>, not <mujoco>",
                root.tag_name().name()
            ),
        )
        .in_file(path));
    }
    convert(&doc, root, path, main, depth)
}

fn convert(
    doc: &roxmltree::Document<'_>,
    node: roxmltree::Node<'_, '_>,
    file: &Path,
    main: &Path,
    depth: usize,
) -> Result<Element> {
    let mut children = Vec::new();
    for child in node.children().filter(|c| c.is_element()) {
        if child.tag_name().name() == "include" {
            let name = child.attribute("file").ok_or_else(|| {
                Error::invalid(
                    format!("{} line {} <include>", file.display(), line(doc, child)),
                    "has no file attribute",
                )
            })?;
            let folder = main.parent().unwrap_or(Path::new("."));
            let included = load(&folder.join(name), main, depth + 1)?;
            children.extend(included.children);
        } else {
            children.push(convert(doc, child, file, main, depth)?);
        }
    }
    Ok(Element {
        name: node.tag_name().name().to_owned(),
        attrs: node
            .attributes()
            .map(|a| (a.name().to_owned(), a.value().to_owned()))
            .collect(),
        children,
        file: file.to_owned(),
        line: line(doc, node),
    })
}

fn line(doc: &roxmltree::Document<'_>, node: roxmltree::Node<'_, '_>) -> u32 {
    doc.text_pos_at(node.range().start).row
}

/// The `<compiler>` settings that change what numbers mean.
struct Compiler {
    /// Radians per unit of the file's angles.
    angle: f64,
    eulerseq: [u8; 3],
    meshdir: PathBuf,
}

/// Attribute defaults per class: `class name -> element kind -> attributes`, each class
/// holding its parents' attributes under its own.
type Defaults = HashMap<String, HashMap<String, Vec<(String, String)>>>;

fn collect_defaults(e: &Element, parent: Option<&str>, out: &mut Defaults) -> Result<()> {
    let class = match (e.attr("class"), parent) {
        (Some(c), _) => c.to_owned(),
        (None, None) => "main".to_owned(),
        (None, Some(_)) => return Err(e.error("a nested <default> needs a class")),
    };
    let mut own = parent.and_then(|p| out.get(p).cloned()).unwrap_or_default();
    for child in e.children.iter().filter(|c| c.name != "default") {
        let slot = own.entry(child.name.clone()).or_default();
        for (k, v) in &child.attrs {
            slot.retain(|(key, _)| key != k);
            slot.push((k.clone(), v.clone()));
        }
    }
    out.insert(class.clone(), own);
    for child in e.children.iter().filter(|c| c.name == "default") {
        collect_defaults(child, Some(&class), out)?;
    }
    Ok(())
}

/// An element's attributes with its class's defaults beneath them.
struct Attrs<'a> {
    element: &'a Element,
    defaults: Option<&'a Vec<(String, String)>>,
}

impl<'a> Attrs<'a> {
    fn new(element: &'a Element, defaults: &'a Defaults, childclass: &str) -> Result<Self> {
        let class = element.attr("class").unwrap_or(childclass);
        let table = defaults
            .get(class)
            .ok_or_else(|| element.error(format!("class \"{class}\" is not defined")))?;
        Ok(Attrs {
            element,
            defaults: table.get(&element.name),
        })
    }

    fn get(&self, key: &str) -> Option<&'a str> {
        self.element.attr(key).or_else(|| {
            self.defaults
                .and_then(|d| d.iter().find(|(k, _)| k == key).map(|(_, v)| v.as_str()))
        })
    }

    fn numbers(&self, key: &str) -> Result<Option<Vec<f64>>> {
        let Some(text) = self.get(key) else {
            return Ok(None);
        };
        text.split_whitespace()
            .map(|t| {
                t.parse::<f64>()
                    .ok()
                    .filter(|v| v.abs() <= NUMBER_LIMIT)
                    .ok_or_else(|| {
                        self.element.error(format!(
                            "{key}=\"{text}\": not numbers within +-{NUMBER_LIMIT:e}"
                        ))
                    })
            })
            .collect::<Result<Vec<_>>>()
            .map(Some)
    }

    /// `key` as exactly `N` numbers, or `default`.
    fn fixed<const N: usize>(&self, key: &str, default: [f64; N]) -> Result<[f64; N]> {
        match self.numbers(key)? {
            None => Ok(default),
            Some(v) => v.try_into().map_err(|v: Vec<f64>| {
                self.element
                    .error(format!("{key} has {} numbers, expected {N}", v.len()))
            }),
        }
    }

    fn vec3(&self, key: &str, default: DVec3) -> Result<DVec3> {
        Ok(DVec3::from_array(self.fixed(key, default.to_array())?))
    }

    /// The frame's orientation from whichever of MuJoCo's five forms is given.
    fn orientation(&self, c: &Compiler) -> Result<DQuat> {
        let given: Vec<&str> = ["quat", "euler", "axisangle", "xyaxes", "zaxis"]
            .into_iter()
            .filter(|k| self.element.attr(k).is_some())
            .collect();
        if given.len() > 1 {
            return Err(self.element.error(format!(
                "gives its orientation twice ({})",
                given.join(", ")
            )));
        }
        let q = match given.first().copied() {
            None | Some("quat") => {
                let [w, x, y, z] = self.fixed("quat", [1.0, 0.0, 0.0, 0.0])?;
                DQuat::from_xyzw(x, y, z, w)
            }
            Some("euler") => {
                let e = self.fixed("euler", [0.0; 3])?;
                let mut q = DQuat::IDENTITY;
                for (&axis, angle) in c.eulerseq.iter().zip(e) {
                    let r = DQuat::from_axis_angle(unit_axis(axis), angle * c.angle);
                    q = if axis.is_ascii_lowercase() {
                        q * r
                    } else {
                        r * q
                    };
                }
                q
            }
            Some("axisangle") => {
                let [x, y, z, a] = self.fixed("axisangle", [0.0, 0.0, 1.0, 0.0])?;
                DQuat::from_axis_angle(nonzero(self.element, DVec3::new(x, y, z))?, a * c.angle)
            }
            Some("xyaxes") => {
                let v = self.fixed("xyaxes", [1.0, 0.0, 0.0, 0.0, 1.0, 0.0])?;
                let x = nonzero(self.element, DVec3::new(v[0], v[1], v[2]))?;
                let y = DVec3::new(v[3], v[4], v[5]);
                let y = nonzero(self.element, y - x * x.dot(y))?;
                DQuat::from_mat3(&glam::DMat3::from_cols(x, y, x.cross(y)))
            }
            _ => {
                let z = nonzero(self.element, self.vec3("zaxis", DVec3::Z)?)?;
                DQuat::from_rotation_arc(DVec3::Z, z)
            }
        };
        if !(q.length() > 1e-12) {
            return Err(self.element.error("has a zero quaternion"));
        }
        Ok(q.normalize())
    }
}

fn unit_axis(axis: u8) -> DVec3 {
    match axis.to_ascii_lowercase() {
        b'x' => DVec3::X,
        b'y' => DVec3::Y,
        _ => DVec3::Z,
    }
}

fn nonzero(e: &Element, v: DVec3) -> Result<DVec3> {
    v.try_normalize()
        .ok_or_else(|| e.error("has a zero-length axis"))
}

/// Reads the hand of an MJCF file: see the module documentation.
pub fn read_hand(path: &Path) -> Result<Hand> {
    hand_from(load(path, path, 0)?, path)
}

/// The hand of MJCF `text`, read as the file `path` (its includes and meshes are found
/// beside that path; the file itself is not read).
pub fn parse_hand(text: &str, path: &Path) -> Result<Hand> {
    hand_from(parse(text, path, path, 0)?, path)
}

/// The hand of the expanded document `root` of the file `path`.
fn hand_from(root: Element, path: &Path) -> Result<Hand> {
    let folder = path.parent().unwrap_or(Path::new("."));
    let mut compiler = Compiler {
        angle: std::f64::consts::PI / 180.0,
        eulerseq: *b"xyz",
        meshdir: folder.to_owned(),
    };
    let mut defaults = Defaults::new();
    defaults.insert("main".into(), HashMap::new());
    for e in &root.children {
        match e.name.as_str() {
            "compiler" => {
                match e.attr("angle") {
                    None | Some("degree") => {}
                    Some("radian") => compiler.angle = 1.0,
                    Some(other) => {
                        return Err(
                            e.error(format!("angle=\"{other}\": expected degree or radian"))
                        );
                    }
                }
                if let Some(seq) = e.attr("eulerseq") {
                    let b = seq.as_bytes();
                    if b.len() != 3 || !b.iter().all(|c| b"xyzXYZ".contains(c)) {
                        return Err(
                            e.error(format!("eulerseq=\"{seq}\": expected three of x y z X Y Z"))
                        );
                    }
                    compiler.eulerseq = [b[0], b[1], b[2]];
                }
                if e.attr("coordinate").is_some_and(|c| c != "local") {
                    return Err(e.error("only coordinate=\"local\" frames are read"));
                }
                if let Some(dir) = e.attr("meshdir") {
                    compiler.meshdir = folder.join(dir);
                }
            }
            "default" => collect_defaults(e, None, &mut defaults)?,
            _ => {}
        }
    }
    let mut meshes = HashMap::new();
    for asset in root.children.iter().filter(|e| e.name == "asset") {
        for m in asset.children.iter().filter(|e| e.name == "mesh") {
            let a = Attrs::new(m, &defaults, "main")?;
            let file = a.get("file").ok_or_else(|| m.error("has no file"))?;
            let name = a.get("name").map(str::to_owned).unwrap_or_else(|| {
                Path::new(file)
                    .file_stem()
                    .map_or(String::new(), |s| s.to_string_lossy().into_owned())
            });
            let scale = a.vec3("scale", DVec3::ONE)?;
            meshes.insert(name, (compiler.meshdir.join(file), scale));
        }
    }
    let mut hand = Hand::default();
    let tops: Vec<&Element> = root
        .children
        .iter()
        .filter(|e| e.name == "worldbody")
        .flat_map(|w| w.children.iter().filter(|e| e.name == "body"))
        .filter(|b| has_joint(b))
        .collect();
    let top = match tops.as_slice() {
        [one] => *one,
        [] => {
            return Err(Error::invalid(
                path.display().to_string(),
                "has no body with a joint under <worldbody>: not a hand",
            ));
        }
        many => {
            let names: Vec<String> = many.iter().map(|b| b.at()).collect();
            return Err(Error::invalid(
                path.display().to_string(),
                format!(
                    "has several top-level bodies with joints ({}); give a file with one hand",
                    names.join(", ")
                ),
            ));
        }
    };
    let mut reader = Reader {
        compiler: &compiler,
        defaults: &defaults,
        meshes: &meshes,
        loaded: HashMap::new(),
        hand: &mut hand,
    };
    reader.body(top, None, "main")?;
    let joints: HashMap<String, usize> = reader
        .hand
        .joints
        .iter()
        .enumerate()
        .map(|(i, j)| (j.name.clone(), i))
        .collect();
    for t in root.children.iter().filter(|e| e.name == "tendon") {
        for fixed in &t.children {
            if fixed.name != "fixed" {
                continue;
            }
            let a = Attrs::new(fixed, &defaults, "main")?;
            let mut terms = Vec::new();
            for j in fixed.children.iter().filter(|c| c.name == "joint") {
                let ja = Attrs::new(j, &defaults, "main")?;
                let name = ja.get("joint").ok_or_else(|| j.error("names no joint"))?;
                let index = *joints.get(name).ok_or_else(|| {
                    j.error(format!("joint \"{name}\" is not a joint of the hand"))
                })?;
                let [coef] = ja.fixed("coef", [1.0])?;
                terms.push((index, coef));
            }
            let range = limited(&a, fixed)?
                .then(|| a.fixed("range", [0.0, 0.0]))
                .transpose()?;
            reader.hand.tendons.push(Tendon {
                name: a.get("name").unwrap_or_default().to_owned(),
                terms,
                range: range.map(|[lo, hi]| (lo, hi)),
            });
        }
    }
    hand.check().map_err(|e| e.in_file(path))?;
    Ok(hand)
}

fn has_joint(body: &Element) -> bool {
    body.children.iter().any(|c| {
        matches!(c.name.as_str(), "joint" | "freejoint") || (c.name == "body" && has_joint(c))
    })
}

/// Whether a joint or tendon is limited: `limited` true/false, or (auto, MuJoCo's
/// default) when it gives a range.
fn limited(a: &Attrs<'_>, e: &Element) -> Result<bool> {
    match a.get("limited") {
        Some("true") => Ok(true),
        Some("false") => Ok(false),
        None | Some("auto") => Ok(a.get("range").is_some()),
        Some(other) => Err(e.error(format!("limited=\"{other}\": expected true, false or auto"))),
    }
}

struct Reader<'a> {
    compiler: &'a Compiler,
    defaults: &'a Defaults,
    meshes: &'a HashMap<String, (PathBuf, DVec3)>,
    /// Mesh vertices and faces read so far, by asset name.
    loaded: HashMap<String, (Vec<DVec3>, Vec<[u32; 3]>)>,
    hand: &'a mut Hand,
}

impl Reader<'_> {
    fn body(&mut self, e: &Element, parent: Option<usize>, childclass: &str) -> Result<()> {
        let childclass = e.attr("childclass").unwrap_or(childclass).to_owned();
        if !self.defaults.contains_key(&childclass) {
            return Err(e.error(format!("childclass \"{childclass}\" is not defined")));
        }
        let a = Attrs::new(e, self.defaults, "main")?;
        let index = self.hand.bodies.len();
        let first_joint = self.hand.joints.len();
        self.hand.bodies.push(Body {
            name: e.attr("name").unwrap_or_default().to_owned(),
            parent,
            pos: a.vec3("pos", DVec3::ZERO)?,
            quat: a.orientation(self.compiler)?,
            joints: first_joint..first_joint,
        });
        for child in &e.children {
            match child.name.as_str() {
                "joint" => self.joint(child, index, &childclass)?,
                "freejoint" => return Err(child.error(
                    "free joints are not read: the hand's root pose is the wrist pose of the grasp",
                )),
                "geom" => self.geom(child, index, &childclass)?,
                "site" => self.site(child, index, &childclass)?,
                "frame" => return Err(child.error("<frame> elements are not read")),
                _ => {}
            }
        }
        self.hand.bodies[index].joints = first_joint..self.hand.joints.len();
        for child in e.children.iter().filter(|c| c.name == "body") {
            self.body(child, Some(index), &childclass)?;
        }
        Ok(())
    }

    fn joint(&mut self, e: &Element, body: usize, childclass: &str) -> Result<()> {
        let a = Attrs::new(e, self.defaults, childclass)?;
        let (kind, angular) = match a.get("type").unwrap_or("hinge") {
            "hinge" => (JointKind::Hinge, true),
            "slide" => (JointKind::Slide, false),
            other => {
                return Err(e.error(format!(
                    "type=\"{other}\": only hinge and slide joints are read"
                )));
            }
        };
        let unit = if angular { self.compiler.angle } else { 1.0 };
        let range = if limited(&a, e)? {
            let [lo, hi] = a.fixed("range", [0.0, 0.0])?;
            if !(lo <= hi) {
                return Err(e.error(format!("range {lo} {hi} is empty")));
            }
            Some((lo * unit, hi * unit))
        } else {
            None
        };
        let [reference] = a.fixed("ref", [0.0])?;
        self.hand.joints.push(Joint {
            name: a.get("name").unwrap_or_default().to_owned(),
            body,
            kind,
            pos: a.vec3("pos", DVec3::ZERO)?,
            axis: nonzero(e, a.vec3("axis", DVec3::Z)?)?,
            range,
            reference: reference * unit,
        });
        Ok(())
    }

    fn geom(&mut self, e: &Element, body: usize, childclass: &str) -> Result<()> {
        let a = Attrs::new(e, self.defaults, childclass)?;
        let size = a.numbers("size")?.unwrap_or_default();
        let s = |i: usize| size.get(i).copied().unwrap_or(0.0);
        let kind = a.get("type").unwrap_or("sphere");
        let (mut pos, mut quat) = (a.vec3("pos", DVec3::ZERO)?, a.orientation(self.compiler)?);
        let mut half = s(1);
        if let Some(v) = a.numbers("fromto")? {
            if !matches!(kind, "capsule" | "cylinder" | "box" | "ellipsoid") {
                return Err(e.error(format!("fromto does not apply to a {kind}")));
            }
            let v: [f64; 6] = v.try_into().map_err(|v: Vec<f64>| {
                e.error(format!("fromto has {} numbers, expected 6", v.len()))
            })?;
            let (from, to) = (DVec3::new(v[0], v[1], v[2]), DVec3::new(v[3], v[4], v[5]));
            let axis = nonzero(e, to - from)?;
            pos = 0.5 * (from + to);
            quat = DQuat::from_rotation_arc(DVec3::Z, axis);
            half = 0.5 * (to - from).length();
        }
        let shape = match kind {
            "sphere" => Shape::Sphere { radius: s(0) },
            "capsule" => Shape::Capsule { radius: s(0), half },
            "cylinder" => Shape::Cylinder { radius: s(0), half },
            "box" => Shape::Box {
                half: DVec3::new(s(0), s(1), s(2)),
            },
            "ellipsoid" => Shape::Ellipsoid {
                radii: DVec3::new(s(0), s(1), s(2)),
            },
            "mesh" => {
                let name = a
                    .get("mesh")
                    .ok_or_else(|| e.error("a mesh geom names no mesh"))?;
                let (vertices, faces) = self.mesh(e, name)?;
                Shape::Mesh { vertices, faces }
            }
            other => return Err(e.error(format!("type=\"{other}\" geoms are not read"))),
        };
        let int = |key: &str| -> Result<i64> {
            a.get(key).map_or(Ok(1), |t| {
                t.trim()
                    .parse()
                    .map_err(|_| e.error(format!("{key}=\"{t}\": not an integer")))
            })
        };
        let [group] = a.fixed("group", [0.0])?;
        self.hand.geoms.push(Geom {
            name: a.get("name").unwrap_or_default().to_owned(),
            body,
            shape,
            pos,
            quat,
            collides: int("contype")? != 0 || int("conaffinity")? != 0,
            group: group as i32,
        });
        Ok(())
    }

    fn mesh(&mut self, e: &Element, name: &str) -> Result<(Vec<DVec3>, Vec<[u32; 3]>)> {
        if let Some(m) = self.loaded.get(name) {
            return Ok(m.clone());
        }
        let (file, scale) = self
            .meshes
            .get(name)
            .ok_or_else(|| e.error(format!("mesh \"{name}\" is not an asset of the file")))?;
        let read = crate::io::read_mesh_file(file)?;
        let vertices = read
            .mesh
            .positions()
            .iter()
            .map(|p| p.as_dvec3() * *scale)
            .collect();
        let m = (vertices, read.mesh.faces);
        self.loaded.insert(name.to_owned(), m.clone());
        Ok(m)
    }

    fn site(&mut self, e: &Element, body: usize, childclass: &str) -> Result<()> {
        let a = Attrs::new(e, self.defaults, childclass)?;
        self.hand.sites.push(Site {
            name: a.get("name").unwrap_or_default().to_owned(),
            body,
            pos: a.vec3("pos", DVec3::ZERO)?,
            quat: a.orientation(self.compiler)?,
        });
        Ok(())
    }
}
