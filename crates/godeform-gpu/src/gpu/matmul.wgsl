// Batched matmul out[b] = act(op(A[b]) op(B[b or 0]) + bias), 16 x 16 tiles in
// workgroup memory, one output per invocation; workgroup (x, y, z) = (column tile,
// row tile, batch element).

struct Params {
    m: u32,
    n: u32,
    k: u32,
    a_stride: u32,
    b_stride: u32,
    // bit 0: trans_a, bit 1: trans_b, bit 2: has bias, bits 8..15: activation code.
    flags: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read> bias: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;

const TILE: u32 = 16u;
var<workgroup> tile_a: array<array<f32, 16>, 16>;
var<workgroup> tile_b: array<array<f32, 16>, 16>;

// op(A)[row, col] of batch element bi, or 0 outside the matrix.
fn load_a(bi: u32, row: u32, col: u32) -> f32 {
    if row >= p.m || col >= p.k {
        return 0.0;
    }
    let base = bi * p.a_stride;
    if (p.flags & 1u) != 0u {
        return a[base + col * p.m + row];
    }
    return a[base + row * p.k + col];
}

// op(B)[row, col] of batch element bi, or 0 outside the matrix.
fn load_b(bi: u32, row: u32, col: u32) -> f32 {
    if row >= p.k || col >= p.n {
        return 0.0;
    }
    let base = bi * p.b_stride;
    if (p.flags & 2u) != 0u {
        return b[base + col * p.k + row];
    }
    return b[base + row * p.n + col];
}

@compute @workgroup_size(16, 16, 1)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let bi = wg.z;
    let row = wg.y * TILE + lid.y;
    let col = wg.x * TILE + lid.x;
    var acc = 0.0;
    let tiles = (p.k + TILE - 1u) / TILE;
    for (var t = 0u; t < tiles; t++) {
        tile_a[lid.y][lid.x] = load_a(bi, row, t * TILE + lid.x);
        tile_b[lid.y][lid.x] = load_b(bi, t * TILE + lid.y, col);
        workgroupBarrier();
        for (var i = 0u; i < TILE; i++) {
            acc = fma(tile_a[lid.y][i], tile_b[i][lid.x], acc);
        }
        workgroupBarrier();
    }
    if row < p.m && col < p.n {
        if (p.flags & 4u) != 0u {
            acc += bias[col];
        }
        out[(bi * p.m + row) * p.n + col] = activate(acc, (p.flags >> 8u) & 255u);
    }
}
