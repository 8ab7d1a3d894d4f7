// Reductions over contiguous segments of rows (serialized pooling): out[s, c] = max
// (op 0) or mean (op 1) of x[r, c] for offsets[s] <= r < offsets[s + 1] (offsets stored
// as f32), 0 for an empty segment. One invocation per output value.

struct Params {
    segments: u32,
    c: u32,
    op: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> offsets: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(256, 1, 1)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wg, groups, lid, 256u);
    if i >= p.segments * p.c {
        return;
    }
    let s = i / p.c;
    let ch = i % p.c;
    let start = u32(offsets[s]);
    let end = u32(offsets[s + 1u]);
    if end <= start {
        out[i] = 0.0;
        return;
    }
    var acc = select(x[start * p.c + ch], 0.0, p.op == 1u);
    for (var r = start; r < end; r++) {
        let v = x[r * p.c + ch];
        acc = select(max(acc, v), acc + v, p.op == 1u);
    }
    out[i] = select(acc, acc / f32(end - start), p.op == 1u);
}
