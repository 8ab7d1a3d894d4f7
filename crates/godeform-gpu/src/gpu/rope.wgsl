// Rotary position embedding on tokens first.. of x [B, n, heads * dh], per head:
// out = x * cos + rotate_half(x) * sin, rotate_half(x) = (-x[half..], x[..half]),
// with cos and sin tables [n - first, dh] (the Hugging Face convention). Earlier tokens
// (class and register tokens) are copied unchanged.

struct Params {
    len: u32,
    n: u32,
    heads: u32,
    dh: u32,
    first: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> cos_t: array<f32>;
@group(0) @binding(3) var<storage, read> sin_t: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(256, 1, 1)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wg, groups, lid, 256u);
    if i >= p.len {
        return;
    }
    let width = p.heads * p.dh;
    let token = (i / width) % p.n;
    let d = i % p.dh;
    if token < p.first {
        out[i] = x[i];
        return;
    }
    let half = p.dh / 2u;
    let row = (token - p.first) * p.dh + d;
    let partner = select(x[i - half], -x[i + half], d < half);
    out[i] = x[i] * cos_t[row] + partner * sin_t[row];
}
