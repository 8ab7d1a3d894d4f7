"""A synthesised hand grasp tried against physics (MuJoCo), DexGraspNet's test.

    python scripts/grasp_sim.py GRASP.json OBJECT_MESH [--object-size METRES] [--format text|json]

The object is a mesh (any format godeform reads through trimesh: PLY, OBJ, GLB, STL),
in the frame and units of the shape the grasp was planned on; it is scaled by the grasp
JSON's ``scale`` (metres per shape unit) and split into convex pieces by CoACD (MuJoCo
collides convex hulls). The hand is the grasp's MJCF file, fixed in the world at its own
frame; the object is placed where the grasp puts it (``object_from_hand`` inverted) on
a free joint.

Protocol (DexGraspNet, Wang et al. 2023): no gravity; the hand starts at the grasp's
joints and its position actuators are set to the closing targets (``close``), and the
simulation settles for :data:`SETTLE` s; then, from that state, a force of the object's
weight (mass x 9.81 m/s^2) pulls the object along each of the six axis directions in
turn for :data:`PULL` s. The grasp holds when the object moves less than
:data:`HOLD` (2 cm) in every direction. Object mass :data:`MASS` kg, friction
:data:`FRICTION` on every hand and object geom (MuJoCo's sliding friction; torsional and
rolling as the hand model states).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

#: The object's mass, kg.
MASS = 0.1
#: Sliding friction of every contact.
FRICTION = 0.5
#: Seconds the closed hand settles before the pulls.
SETTLE = 0.5
#: Seconds of each pull.
PULL = 1.0
#: The largest displacement of a held object, metres.
HOLD = 0.02
#: CoACD's concavity threshold (its default).
CONCAVITY = 0.05
#: CoACD's tree search, a third of its default (150 iterations, 20 nodes, 50 voxels in
#: the preprocessing): three times faster on the dataset's mugs (45 s -> 14 s) at the
#: same concavity threshold.
SEARCH = {"mcts_iterations": 60, "mcts_nodes": 10, "preprocess_resolution": 30}


def convex_pieces(vertices: np.ndarray, faces: np.ndarray, *, convex: bool = False, seed: int = 0):
    """The mesh as convex pieces ``[(V, F), ...]``: CoACD's decomposition, or the mesh
    itself when it is known to be ``convex``."""
    vertices = np.asarray(vertices, np.float64)
    faces = np.asarray(faces, np.int64)
    if convex:
        return [(vertices, faces)]
    import coacd

    coacd.set_log_level("error")
    parts = coacd.run_coacd(coacd.Mesh(vertices, faces), threshold=CONCAVITY, seed=seed, **SEARCH)
    return [(np.asarray(v, np.float64), np.asarray(f, np.int64)) for v, f in parts]


def _quat_wxyz(rotation: np.ndarray) -> np.ndarray:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(rotation, np.float64).reshape(9))
    return q


def build(hand_xml: str | Path, pieces, hand_from_object: np.ndarray):
    """The MuJoCo model: the hand fixed at its frame, the object's convex pieces on a
    free body at ``hand_from_object``, no gravity, one friction for all."""
    import mujoco

    spec = mujoco.MjSpec.from_file(str(hand_xml))
    spec.option.gravity = [0.0, 0.0, 0.0]
    for g in spec.geoms:
        g.friction[0] = FRICTION
    body = spec.worldbody.add_body(name="object", pos=hand_from_object[:3, 3], quat=_quat_wxyz(hand_from_object[:3, :3]))
    body.add_freejoint(name="object")
    geoms = []
    for i, (v, f) in enumerate(pieces):
        mesh = spec.add_mesh(name=f"object_{i}")
        mesh.uservert = np.asarray(v, np.float64).ravel().tolist()
        mesh.userface = np.asarray(f, np.int32).ravel().tolist()
        geoms.append(body.add_geom(name=f"object_{i}", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"object_{i}",
                                   friction=[FRICTION, 0.005, 0.0001], density=1.0))
    # At density 1 the mass is the pieces' volume; the density that gives MASS follows.
    volume = spec.compile().body("object").mass[0]
    for g in geoms:
        g.density = MASS / volume
    return spec.compile()


def simulate(hand_xml, grasp: dict, pieces, *, every_pull: bool = False) -> dict:
    """Runs the protocol for a grasp (the JSON of ``godeform grasp --hand``) on an object
    given as convex pieces in the object frame, metres. The pulls stop at the first that
    moves the object :data:`HOLD` or more (the grasp has failed), unless ``every_pull``;
    ``moved`` holds the displacement of each pull made."""
    import mujoco

    object_from_hand = np.asarray(grasp["object_from_hand"], np.float64)
    hand_from_object = np.linalg.inv(object_from_hand)
    model = build(hand_xml, pieces, hand_from_object)
    data = mujoco.MjData(model)
    joints = grasp["joints"]
    close = grasp["close"]
    for name, value in joints.items():
        data.joint(name).qpos[0] = value
    for a in range(model.nu):
        joint = model.joint(model.actuator_trnid[a, 0]).name
        lo, hi = model.actuator_ctrlrange[a]
        data.ctrl[a] = np.clip(close[joint], lo, hi)
    obj = model.body("object").id
    mujoco.mj_forward(model, data)
    start = data.xpos[obj].copy()
    depth = penetration(model, data, obj)
    steps = lambda seconds: int(round(seconds / model.opt.timestep))
    for _ in range(steps(SETTLE)):
        mujoco.mj_step(model, data)
    settled = (data.qpos.copy(), data.qvel.copy(), data.act.copy() if model.na else None)
    drift = float(np.linalg.norm(data.xpos[obj] - start))
    weight = MASS * 9.81
    moved = []
    for axis in range(6):
        if not every_pull and (drift >= HOLD or (moved and moved[-1] >= HOLD)):
            break
        data.qpos[:], data.qvel[:] = settled[0], settled[1]
        mujoco.mj_forward(model, data)
        before = data.xpos[obj].copy()
        force = np.zeros(3)
        force[axis % 3] = weight if axis < 3 else -weight
        for _ in range(steps(PULL)):
            data.xfrc_applied[obj, :3] = force
            mujoco.mj_step(model, data)
        data.xfrc_applied[obj] = 0
        moved.append(float(np.linalg.norm(data.xpos[obj] - before)))
    return {
        "success": bool(len(moved) == 6 and max(moved) < HOLD and drift < HOLD),
        "moved": moved,
        "settle_drift": drift,
        "penetration": depth,
    }


def penetration(model, data, body: int) -> float:
    """The deepest overlap (metres, >= 0) of the hand with the object's pieces in the
    current state: MuJoCo's contact distances of the geoms of ``body``."""
    deepest = 0.0
    for c in data.contact[: data.ncon]:
        if body in (model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2]):
            deepest = max(deepest, -float(c.dist))
    return deepest


def from_synthesis(hand, g: dict) -> dict:
    """The grasp of ``godeform.Hand.grasp``'s result ``g`` in the JSON form of ``godeform
    grasp --hand`` that :func:`simulate` reads (``object_from_hand``, ``joints`` and
    ``close`` by name)."""
    return {
        "object_from_hand": np.asarray(g["root"]).tolist(),
        "joints": dict(zip(hand.joint_names, np.asarray(g["q"]).tolist())),
        "close": dict(zip(hand.joint_names, np.asarray(g["close"]).tolist())),
    }


def read_mesh(path: Path):
    import trimesh

    mesh = trimesh.load(path, force="mesh", process=False)
    return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("grasp", type=Path, help="the JSON of godeform grasp --hand")
    ap.add_argument("mesh", type=Path, help="the object's mesh, in the shape's frame and units")
    ap.add_argument("--format", choices=["text", "json"], default="text")
    args = ap.parse_args(argv)
    grasp = json.loads(args.grasp.read_text())
    vertices, faces = read_mesh(args.mesh)
    started = time.perf_counter()
    pieces = convex_pieces(vertices * grasp["scale"], faces)
    decomposed = time.perf_counter() - started
    result = simulate(grasp["hand"], grasp, pieces)
    result.update(pieces=len(pieces), decompose_s=decomposed, simulate_s=time.perf_counter() - started - decomposed)
    if args.format == "json":
        print(json.dumps(result))
    else:
        verdict = "holds" if result["success"] else "slips"
        print(f"{verdict}: moved {max(result['moved'], default=0.0) * 100:.2f} cm at most "
              f"(settling {result['settle_drift'] * 100:.2f} cm, penetrating {result['penetration'] * 1000:.1f} mm at the start); "
              f"{len(pieces)} convex pieces")
    return 0 if result["success"] else 1


if __name__ == "__main__":
    sys.exit(main())
