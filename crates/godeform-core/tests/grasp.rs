//! Grasp quality on cases with known answers, the conic programs against the closed
//! forms, the pyramids bracketing the exact cones, and grasp transfer.

use godeform_core::Vec3;
use godeform_core::grasp::{
    Cones, Contact, EpsilonOptions, Grasp, WrenchFrame, epsilon_with, force_closure,
    force_closure_with, quality, support, support_program, transfer,
};
use godeform_core::io::grasp_json::{grasp_from_json, grasp_to_json};
use godeform_core::rng::Rng;

const UNIT: WrenchFrame = WrenchFrame {
    center: Vec3::ZERO,
    torque_scale: 1.0,
};

/// Contacts on the unit sphere at `positions`, pushing towards the centre.
fn on_sphere(positions: &[Vec3], friction: f64) -> Grasp {
    Grasp {
        contacts: positions
            .iter()
            .map(|&p| Contact {
                position: p.normalize(),
                normal: -p.normalize(),
            })
            .collect(),
        friction,
        torque_scale: None,
    }
}

fn ring(count: usize, friction: f64) -> Grasp {
    let positions: Vec<Vec3> = (0..count)
        .map(|i| {
            let a = std::f32::consts::TAU * i as f32 / count as f32;
            Vec3::new(a.cos(), 0.0, a.sin())
        })
        .collect();
    on_sphere(&positions, friction)
}

fn random_grasp(rng: &mut Rng, count: usize) -> Grasp {
    let v = |rng: &mut Rng| {
        Vec3::new(
            rng.normal() as f32,
            rng.normal() as f32,
            rng.normal() as f32,
        )
    };
    let positions: Vec<Vec3> = (0..count).map(|_| v(rng)).collect();
    let mut g = on_sphere(&positions, 0.3 + 0.4 * rng.next_f64());
    // Tilt the normals off the radial direction a little.
    for c in &mut g.contacts {
        c.normal = (c.normal + 0.3 * v(rng)).normalize();
    }
    g
}

#[test]
fn two_antipodal_contacts_are_not_in_force_closure() {
    let g = on_sphere(&[Vec3::X, -Vec3::X], 0.8);
    let c = force_closure(&g, &UNIT).unwrap();
    // No force produces torque about the axis through the contacts.
    assert_eq!(c.rank, 5);
    assert!(!c.force_closure);
    // The forces themselves balance with margin (squeezing), so only the rank fails.
    assert!(c.margin.unwrap() > 0.1, "{c:?}");
    assert_eq!(quality(&g, &UNIT).unwrap().epsilon.epsilon, 0.0);
}

#[test]
fn two_contacts_sharing_a_normal_have_no_balanced_forces() {
    // Met by the hand grasp search: two fingertips on one flat patch. The solver used to
    // stall on the six dependent rows of this rank-5 grasp map instead of answering.
    let n = Vec3::new(-0.29028517, 0.0, 0.9569402);
    let g = Grasp {
        contacts: vec![
            Contact {
                position: Vec3::new(0.00043251153, -4.3139065e-5, -0.039896518),
                normal: n,
            },
            Contact {
                position: Vec3::new(-0.00085675303, 0.020738553, -0.043847043),
                normal: n,
            },
        ],
        friction: 0.5,
        torque_scale: None,
    };
    let frame = WrenchFrame {
        center: Vec3::new(-0.004855502, -0.005612679, 0.001247317),
        torque_scale: 0.056122930170034904,
    };
    let c = force_closure(&g, &frame).unwrap();
    assert_eq!((c.rank, c.margin, c.force_closure), (5, None, false));
}

#[test]
fn two_finger_margins_follow_the_friction_cones() {
    // Two contacts balance strictly inside their cones exactly when the line between
    // them lies inside both (the classic two-finger condition): random pairs, normals
    // tilted off that line by up to twice the cone's half-angle, away from the boundary.
    let mut rng = Rng::new(11);
    let mut checked = [0, 0];
    for _ in 0..200 {
        let mu = 0.2 + 0.8 * rng.next_f64();
        let half = mu.atan();
        let p1 = Vec3::new(
            rng.normal() as f32,
            rng.normal() as f32,
            rng.normal() as f32,
        );
        let p2 = Vec3::new(
            rng.normal() as f32,
            rng.normal() as f32,
            rng.normal() as f32,
        );
        let line = (p2 - p1).normalize();
        let tilted = |axis: Vec3, angle: f64, rng: &mut Rng| {
            let side = axis.any_orthonormal_vector();
            let turn =
                glam::Quat::from_axis_angle(axis, (std::f64::consts::TAU * rng.next_f64()) as f32);
            let off = turn * side;
            (axis * (angle.cos() as f32) + off * (angle.sin() as f32)).normalize()
        };
        let (a1, a2) = (2.0 * half * rng.next_f64(), 2.0 * half * rng.next_f64());
        if (a1 - half).abs() < 0.03 || (a2 - half).abs() < 0.03 {
            continue;
        }
        let g = Grasp {
            contacts: vec![
                Contact {
                    position: p1,
                    normal: tilted(line, a1, &mut rng),
                },
                Contact {
                    position: p2,
                    normal: tilted(-line, a2, &mut rng),
                },
            ],
            friction: mu,
            torque_scale: None,
        };
        let c = force_closure(&g, &UNIT).unwrap();
        let inside = a1 < half && a2 < half;
        assert_eq!(
            c.margin.is_some_and(|m| m > 1e-7),
            inside,
            "mu {mu}, angles {a1} {a2}: {c:?}"
        );
        assert!(!c.force_closure);
        checked[usize::from(inside)] += 1;
    }
    assert!(checked[0] > 40 && checked[1] > 20, "{checked:?}");
}

#[test]
fn three_contacts_at_120_degrees_are_in_force_closure_and_epsilon_is_invariant() {
    let g = ring(3, 0.5);
    let q = quality(&g, &UNIT).unwrap();
    assert!(q.closure.force_closure, "{q:?}");
    assert_eq!(q.closure.rank, 6);
    assert!(q.epsilon.epsilon > 0.01, "{q:?}");
    // The minimiser is a nearest boundary point: the radial program agrees there.
    assert!(
        (q.epsilon.radial - q.epsilon.epsilon).abs() < 1e-5 * (1.0 + q.epsilon.epsilon),
        "{q:?}"
    );
    // Turning the grasp (and the object) does not change it.
    let turn = glam::Quat::from_euler(glam::EulerRot::XYZ, 0.3, 1.1, -0.7);
    let turned = Grasp {
        contacts: g
            .contacts
            .iter()
            .map(|c| Contact {
                position: turn * c.position,
                normal: turn * c.normal,
            })
            .collect(),
        ..g.clone()
    };
    let pose = godeform_core::render::camera::Pose {
        rotation: glam::Mat3::from_quat(turn),
        translation: glam::Vec3::ZERO,
    };
    let by_pose = g.moved_by(&pose);
    for (a, b) in by_pose.contacts.iter().zip(&turned.contacts) {
        assert!(a.position.distance(b.position) < 1e-6 && a.normal.distance(b.normal) < 1e-6);
    }
    assert_eq!(by_pose.friction, turned.friction);
    // Moved as well (the wrench frame's centre moved with it), the same grasp.
    let shift = glam::Vec3::new(0.3, -1.0, 2.0);
    let moved = g.moved_by(&godeform_core::render::camera::Pose {
        translation: shift,
        ..pose
    });
    let frame = WrenchFrame {
        center: UNIT.center + shift,
        ..UNIT
    };
    let qm = quality(&moved, &frame).unwrap();
    assert!(
        (qm.epsilon.epsilon - q.epsilon.epsilon).abs() < 1e-6,
        "{qm:?} vs {q:?}"
    );
    let qt = quality(&turned, &UNIT).unwrap();
    assert!(
        (qt.epsilon.epsilon - q.epsilon.epsilon).abs() < 1e-6,
        "{qt:?} vs {q:?}"
    );
    // More friction, a better grasp; no friction, no closure with three contacts.
    let more = quality(&ring(3, 0.9), &UNIT).unwrap();
    assert!(more.epsilon.epsilon > q.epsilon.epsilon);
    assert!(!force_closure(&ring(3, 0.0), &UNIT).unwrap().force_closure);
}

#[test]
fn normals_all_on_one_side_cannot_close() {
    // Four contacts on the lower cap, all pushing up-ish: no normal force balances.
    let positions = [
        Vec3::new(0.3, -1.0, 0.0),
        Vec3::new(-0.3, -1.0, 0.0),
        Vec3::new(0.0, -1.0, 0.3),
        Vec3::new(0.0, -1.0, -0.3),
    ];
    let g = on_sphere(&positions, 0.2);
    let c = force_closure(&g, &UNIT).unwrap();
    assert!(!c.force_closure);
    assert!(c.margin.is_none_or(|m| m <= 0.0), "{c:?}");
    assert_eq!(quality(&g, &UNIT).unwrap().epsilon.epsilon, 0.0);
}

#[test]
fn frictionless_closure_needs_seven_contacts() {
    // The normals of a frictionless grasp must positively span wrench space: 7 contacts
    // on a box-like arrangement with offsets that also produce torques.
    let contacts = [
        (Vec3::new(1.0, 0.3, 0.0), -Vec3::X),
        (Vec3::new(-1.0, -0.3, 0.0), Vec3::X),
        (Vec3::new(0.0, 1.0, 0.3), -Vec3::Y),
        (Vec3::new(0.0, -1.0, -0.3), Vec3::Y),
        (Vec3::new(0.3, 0.0, 1.0), -Vec3::Z),
        (Vec3::new(-0.3, 0.0, -1.0), Vec3::Z),
        (
            Vec3::new(0.5, 0.5, 0.5),
            Vec3::new(-1.0, -1.0, -1.0).normalize(),
        ),
    ];
    let g = Grasp {
        contacts: contacts
            .iter()
            .map(|&(position, normal)| Contact { position, normal })
            .collect(),
        friction: 0.0,
        torque_scale: None,
    };
    let c = force_closure(&g, &UNIT).unwrap();
    assert_eq!(c.rank, 6, "{c:?}");
    // Whether these 7 close is decided by the LP on the pyramids as well (for mu = 0
    // every pyramid edge is the normal): both tests must agree.
    let lp = force_closure_with(&g, &UNIT, Cones::Inscribed(3)).unwrap();
    assert_eq!(c.force_closure, lp.force_closure, "{c:?} {lp:?}");
    let six = Grasp {
        contacts: g.contacts[..6].to_vec(),
        ..g.clone()
    };
    assert!(!force_closure(&six, &UNIT).unwrap().force_closure);
}

/// Seven frictionless contacts whose wrenches span wrench space are in closure exactly
/// when the one-dimensional null space of the 6 x 7 wrench matrix has a strictly
/// positive vector (the forces that balance): a closed-form answer, on random contacts
/// on the faces of a cube, one per face and a seventh anywhere.
#[test]
fn frictionless_closure_matches_the_sign_of_the_wrench_null_vector() {
    let mut rng = Rng::new(21);
    let (mut closed, mut open) = (0, 0);
    for _ in 0..300 {
        // One contact on each face, the seventh on any (so that closure is common).
        let contacts: Vec<Contact> = (0..7)
            .map(|i| {
                let face = if i < 6 { i } else { rng.below(6) as usize };
                let (axis, side) = (face / 2, if face % 2 == 0 { 1.0 } else { -1.0 });
                let mut p = [0f32; 3].map(|_| (2.0 * rng.next_f64() - 1.0) as f32);
                p[axis] = side;
                let mut n = [0f32; 3];
                n[axis] = -side;
                Contact {
                    position: Vec3::from_array(p),
                    normal: Vec3::from_array(n),
                }
            })
            .collect();
        let w = nalgebra::DMatrix::<f64>::from_fn(6, 7, |r, c| {
            let (p, n) = (
                contacts[c].position.as_dvec3(),
                contacts[c].normal.as_dvec3(),
            );
            let t = p.cross(n);
            [n.x, n.y, n.z, t.x, t.y, t.z][r]
        });
        // W^T W is 7 x 7 with one zero eigenvalue when W has rank 6; its eigenvector
        // spans the null space.
        let eig = (w.transpose() * &w).symmetric_eigen();
        let mut order: Vec<usize> = (0..7).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
        if eig.eigenvalues[order[1]] < 1e-8 {
            continue; // rank below 6: not the case this test is about
        }
        let null = eig.eigenvectors.column(order[0]).into_owned();
        let expected = null.iter().all(|&x| x > 1e-9) || null.iter().all(|&x| x < -1e-9);
        let g = Grasp {
            contacts,
            friction: 0.0,
            torque_scale: None,
        };
        let got = force_closure(&g, &UNIT).unwrap();
        assert_eq!(got.force_closure, expected, "{got:?}, null vector {null:?}");
        if expected {
            closed += 1;
        } else {
            open += 1;
        }
    }
    assert!(closed >= 3 && open >= 3, "{closed} closed, {open} open");
}

#[test]
fn the_conic_support_program_equals_the_closed_form() {
    let mut rng = Rng::new(5);
    for trial in 0..8 {
        let g = random_grasp(&mut rng, 2 + trial % 4);
        let frame = WrenchFrame {
            center: Vec3::new(0.1, -0.2, 0.05),
            torque_scale: 0.5 + rng.next_f64(),
        };
        for cones in [Cones::Exact, Cones::Inscribed(6), Cones::Circumscribed(5)] {
            let u: [f64; 6] = std::array::from_fn(|_| rng.normal());
            let closed = support(&g, &frame, u, cones).unwrap().max(0.0);
            let program = support_program(&g, &frame, u, cones).unwrap();
            assert!(
                (closed - program).abs() < 1e-6 * (1.0 + closed.abs()),
                "trial {trial} {cones:?}: {closed} vs {program}"
            );
        }
    }
}

#[test]
fn pyramids_bracket_the_exact_epsilon_and_converge_to_it() {
    let mut rng = Rng::new(11);
    let options = EpsilonOptions::default();
    let mut checked = 0;
    for _ in 0..6 {
        let g = random_grasp(&mut rng, 4);
        let exact = epsilon_with(&g, &UNIT, Cones::Exact, options)
            .unwrap()
            .epsilon;
        if exact == 0.0 {
            continue;
        }
        checked += 1;
        let mut last_gap = f64::INFINITY;
        for k in [4, 8, 16, 32] {
            let inner = epsilon_with(&g, &UNIT, Cones::Inscribed(k), options)
                .unwrap()
                .epsilon;
            let outer = epsilon_with(&g, &UNIT, Cones::Circumscribed(k), options)
                .unwrap()
                .epsilon;
            assert!(
                inner <= exact + 1e-6 && exact <= outer + 1e-6,
                "k {k}: {inner} {exact} {outer}"
            );
            let gap = outer - inner;
            assert!(gap <= last_gap + 1e-9, "k {k}: the bracket grew");
            last_gap = gap;
        }
        assert!(
            last_gap < 0.02 * exact + 1e-6,
            "k 32 bracket {last_gap} for {exact}"
        );
    }
    assert!(checked >= 2, "too few random grasps in closure");
}

#[test]
fn transfer_moves_contacts_with_the_deformation_and_json_round_trips() {
    // A sphere of points scaled by 2 along x: contacts move with it, normals are
    // re-estimated on the stretched surface.
    let mut rng = Rng::new(3);
    let template: Vec<Vec3> = (0..2000)
        .map(|_| {
            Vec3::new(
                rng.normal() as f32,
                rng.normal() as f32,
                rng.normal() as f32,
            )
            .normalize()
        })
        .collect();
    let deformed: Vec<Vec3> = template
        .iter()
        .map(|p| Vec3::new(2.0 * p.x, p.y, p.z))
        .collect();
    let g = ring(3, 0.5);
    let moved = transfer(&g, &template, &deformed, &deformed, 16).unwrap();
    for (a, b) in g.contacts.iter().zip(&moved.contacts) {
        let expected = Vec3::new(2.0 * a.position.x, a.position.y, a.position.z);
        assert!(b.position.distance(expected) < 0.1, "{b:?} vs {expected}");
        // The inward normal of the ellipsoid x^2/4 + y^2 + z^2 = 1.
        let p = b.position;
        let n = -Vec3::new(p.x / 4.0, p.y, p.z).normalize();
        assert!(b.normal.dot(n) > 0.98, "{:?} vs {n}", b.normal);
    }
    let back = grasp_from_json(&grasp_to_json(&moved).unwrap()).unwrap();
    assert_eq!(back.friction, moved.friction);
    for (a, b) in back.contacts.iter().zip(&moved.contacts) {
        assert_eq!(a.position, b.position);
        assert!(a.normal.distance(b.normal) < 1e-6);
    }
    for bad in [
        r#"{"friction": -1, "contacts": [{"position": [0,0,0], "normal": [1,0,0]}]}"#,
        r#"{"friction": 0.5, "contacts": []}"#,
        r#"{"friction": 0.5, "contacts": [{"position": [0,0,0], "normal": [0,0,0]}]}"#,
        r#"{"friction": 0.5}"#,
    ] {
        assert!(grasp_from_json(bad).is_err(), "{bad}");
    }
}
