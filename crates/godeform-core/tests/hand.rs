//! The grasp object's signed distance: to its mesh against a sphere's exact distance on
//! random points, to the nearest tangent plane without one, and bad meshes refused.

use glam::DVec3;
use godeform_core::hand::Object;
use godeform_core::rng::Rng;

/// A latitude-longitude sphere of `radius`: vertices, faces (counter-clockwise seen from
/// outside) and its vertices' outward normals.
fn sphere(radius: f64, rings: usize, sectors: usize) -> (Vec<DVec3>, Vec<[u32; 3]>) {
    let mut v = vec![DVec3::new(0.0, radius, 0.0)];
    for r in 1..rings {
        let polar = std::f64::consts::PI * r as f64 / rings as f64;
        for s in 0..sectors {
            let a = std::f64::consts::TAU * s as f64 / sectors as f64;
            v.push(radius * DVec3::new(polar.sin() * a.cos(), polar.cos(), polar.sin() * a.sin()));
        }
    }
    v.push(DVec3::new(0.0, -radius, 0.0));
    let ring = |r: usize, s: usize| (1 + (r - 1) * sectors + s % sectors) as u32;
    let bottom = (v.len() - 1) as u32;
    let mut f = Vec::new();
    for s in 0..sectors {
        f.push([0, ring(1, s + 1), ring(1, s)]);
        f.push([bottom, ring(rings - 1, s), ring(rings - 1, s + 1)]);
        for r in 1..rings - 1 {
            let (a, b, c, d) = (
                ring(r, s),
                ring(r, s + 1),
                ring(r + 1, s),
                ring(r + 1, s + 1),
            );
            f.push([a, b, d]);
            f.push([a, d, c]);
        }
    }
    (v, f)
}

fn object(radius: f64) -> (Object, Vec<DVec3>, Vec<[u32; 3]>) {
    let (v, f) = sphere(radius, 24, 48);
    let normals: Vec<DVec3> = v.iter().map(|p| p.normalize()).collect();
    let o = Object::new(&v, &normals, &vec![1.0; v.len()]).unwrap();
    (o, v, f)
}

#[test]
fn mesh_signed_distance_is_the_spheres_on_random_points() {
    let radius = 0.04;
    let (plain, v, f) = object(radius);
    let meshed = plain.clone().with_mesh(&v, &f).unwrap();
    // The facets lie inside the sphere by at most the sagitta of the longest edge.
    let sagitta = radius * (1.0 - (std::f64::consts::PI / 24.0).cos());
    let mut rng = Rng::new(5);
    let mut inside = 0;
    for _ in 0..500 {
        let x = DVec3::new(rng.normal(), rng.normal(), rng.normal()).normalize()
            * radius
            * (0.2 + 1.6 * rng.next_f64());
        let exact = x.length() - radius;
        let (d, gradient) = meshed.signed_distance(x);
        assert!(
            d >= exact - 1e-6 && d <= exact + sagitta + 1e-6,
            "{x}: {d} against {exact}"
        );
        if exact.abs() > 2.0 * sagitta {
            assert!(gradient.angle_between(x) < 0.2, "{x}: gradient {gradient}");
        }
        inside += usize::from(d < 0.0);
    }
    assert!(inside > 100 && inside < 400, "{inside}");
    // Without the mesh: the tangent plane of the nearest vertex, its normal the gradient.
    let x = DVec3::new(0.01, 0.05, 0.002);
    let (d, gradient) = plain.signed_distance(x);
    let nearest = v
        .iter()
        .min_by(|a, b| a.distance(x).total_cmp(&b.distance(x)))
        .unwrap();
    assert!((d - (x - *nearest).dot(nearest.normalize())).abs() < 1e-9);
    assert!(gradient.distance(nearest.normalize()) < 1e-9);
}

#[test]
fn bad_object_meshes_are_refused_by_name() {
    let (o, mut v, f) = object(0.04);
    let message = |r: godeform_core::Result<Object>| r.unwrap_err().to_string();
    assert!(message(o.clone().with_mesh(&v, &[])).contains("no faces"));
    let mut beyond = f.clone();
    beyond[7][1] = v.len() as u32;
    assert!(message(o.clone().with_mesh(&v, &beyond)).contains("face 7"));
    v[3].y = f64::NAN;
    assert!(message(o.with_mesh(&v, &f)).contains("vertex 3"));
}
