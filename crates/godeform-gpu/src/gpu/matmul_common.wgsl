// Shared by the matmul kernels (`matmul.wgsl`, `matmul_blocked.wgsl`): batched
// out[b] = act(op(A[b]) op(B[b or 0]) + bias); parameters, bindings, loads and the
// epilogue.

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

// Writes out[bi, row, col] = act(acc + bias[col]) when (row, col) is inside the matrix.
fn store(bi: u32, row: u32, col: u32, acc: f32) {
    if row < p.m && col < p.n {
        var x = acc;
        if (p.flags & 4u) != 0u {
            x += bias[col];
        }
        out[(bi * p.m + row) * p.n + col] = activate(x, (p.flags >> 8u) & 255u);
    }
}
