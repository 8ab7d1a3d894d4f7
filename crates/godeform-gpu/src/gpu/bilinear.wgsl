// Bilinear samples of a feature grid at continuous positions: grid [B, H, W, C]
// (channels last), points [B, N, 2] as (x, y) in grid units with cell centres at
// integers, coordinates clamped to the grid (PyTorch's grid_sample with
// align_corners=False and padding_mode="border", after x = ((u + 1) W - 1) / 2).
// out [B, N, C]; one invocation per output value.

struct Params {
    batch: u32,
    n: u32,
    h: u32,
    w: u32,
    c: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> grid: array<f32>;
@group(0) @binding(2) var<storage, read> points: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(256, 1, 1)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wg, groups, lid, 256u);
    if i >= p.batch * p.n * p.c {
        return;
    }
    let ch = i % p.c;
    let pt = i / p.c;
    let b = pt / p.n;
    let x = clamp(points[pt * 2u], 0.0, f32(p.w - 1u));
    let y = clamp(points[pt * 2u + 1u], 0.0, f32(p.h - 1u));
    let x0 = u32(floor(x));
    let y0 = u32(floor(y));
    let x1 = min(x0 + 1u, p.w - 1u);
    let y1 = min(y0 + 1u, p.h - 1u);
    let fx = x - f32(x0);
    let fy = y - f32(y0);
    let base = b * p.h * p.w;
    let v00 = grid[(base + y0 * p.w + x0) * p.c + ch];
    let v01 = grid[(base + y0 * p.w + x1) * p.c + ch];
    let v10 = grid[(base + y1 * p.w + x0) * p.c + ch];
    let v11 = grid[(base + y1 * p.w + x1) * p.c + ch];
    out[i] = (v00 * (1.0 - fx) + v01 * fx) * (1.0 - fy) + (v10 * (1.0 - fx) + v11 * fx) * fy;
}
