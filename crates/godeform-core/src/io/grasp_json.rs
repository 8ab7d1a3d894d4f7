//! Grasps as JSON:
//! `{"friction": mu, "torque_scale": rho (optional), "contacts": [{"position": [x, y, z],
//! "normal": [x, y, z]}, ...]}`, canonical units, normals pointing into the object
//! (see [`crate::grasp`]). Extra fields (a name, finger ids) are ignored on reading.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::Vec3;
use crate::error::{Error, Result};
use crate::grasp::{Contact, Grasp};

#[derive(Serialize, Deserialize)]
struct ContactJson {
    position: [f32; 3],
    normal: [f32; 3],
}

#[derive(Serialize, Deserialize)]
struct GraspJson {
    friction: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    torque_scale: Option<f64>,
    contacts: Vec<ContactJson>,
}

/// Parses a grasp; a missing field, no contacts, a zero or non-finite normal, or a
/// negative friction coefficient is an error naming it.
pub fn grasp_from_json(text: &str) -> Result<Grasp> {
    let j: GraspJson = super::parse_json("grasp JSON", text)?;
    if !(j.friction.is_finite() && j.friction >= 0.0) {
        return Err(Error::format(
            "grasp JSON",
            format!("friction {}: must be a finite number >= 0", j.friction),
        ));
    }
    if j.torque_scale.is_some_and(|r| !(r.is_finite() && r > 0.0)) {
        return Err(Error::format("grasp JSON", "torque_scale must be > 0"));
    }
    if j.contacts.is_empty() {
        return Err(Error::format("grasp JSON", "no contacts"));
    }
    let contacts = j
        .contacts
        .iter()
        .enumerate()
        .map(|(i, c)| {
            // The normal's length in f64: in f32 a component above about 1.8e19
            // overflows the squared length, and normalising would give a zero normal.
            let (p, n) = (Vec3::from(c.position), Vec3::from(c.normal).as_dvec3());
            let length = n.length();
            if !p.is_finite() || !n.is_finite() || !(length >= 1e-6) {
                return Err(Error::format(
                    "grasp JSON",
                    format!("contact {i}: needs a finite position and a non-zero normal"),
                ));
            }
            Ok(Contact {
                position: p,
                normal: (n / length).as_vec3(),
            })
        })
        .collect::<Result<_>>()?;
    Ok(Grasp {
        contacts,
        friction: j.friction,
        torque_scale: j.torque_scale,
    })
}

/// The JSON text of a grasp.
pub fn grasp_to_json(grasp: &Grasp) -> Result<String> {
    let j = GraspJson {
        friction: grasp.friction,
        torque_scale: grasp.torque_scale,
        contacts: grasp
            .contacts
            .iter()
            .map(|c| ContactJson {
                position: c.position.to_array(),
                normal: c.normal.to_array(),
            })
            .collect(),
    };
    serde_json::to_string_pretty(&j).map_err(|e| Error::format("grasp JSON", e.to_string()))
}

/// Reads a grasp JSON file.
pub fn read_grasp(path: impl AsRef<Path>) -> Result<Grasp> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|e| Error::from(e).in_file(path))?;
    grasp_from_json(&text).map_err(|e| e.in_file(path))
}
