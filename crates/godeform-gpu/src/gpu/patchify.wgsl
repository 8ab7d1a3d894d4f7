// Patches of images [B, C, H, W] as rows [B, (H / s) * (W / s), C * s * s], each patch
// flattened in (channel, row, column) order: with a Conv2d weight [D, C, s, s] seen as
// [D, C * s * s], a matmul (trans_b) of these rows is the patch embedding.

struct Params {
    batch: u32,
    c: u32,
    h: u32,
    w: u32,
    s: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> image: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(256, 1, 1)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wg, groups, lid, 256u);
    let cols = p.c * p.s * p.s;
    let pw = p.w / p.s;
    let patches = (p.h / p.s) * pw;
    if i >= p.batch * patches * cols {
        return;
    }
    let col = i % cols;
    let cell = (i / cols) % patches;
    let b = i / (cols * patches);
    let ch = col / (p.s * p.s);
    let ky = (col / p.s) % p.s;
    let kx = col % p.s;
    let y = (cell / pw) * p.s + ky;
    let x = (cell % pw) * p.s + kx;
    out[i] = image[((b * p.c + ch) * p.h + y) * p.w + x];
}
