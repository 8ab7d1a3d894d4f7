// out[i] = f(x[i], y[i]) for op 0..3 = activation code, 4 = x * scalar, 5 = x + y.

struct Params {
    len: u32,
    op: u32,
    scalar: f32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> y: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(256, 1, 1)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wg, groups, lid, 256u);
    if i >= p.len {
        return;
    }
    switch p.op {
        case 4u: { out[i] = x[i] * p.scalar; }
        case 5u: { out[i] = x[i] + y[i]; }
        default: { out[i] = activate(x[i], p.op); }
    }
}
