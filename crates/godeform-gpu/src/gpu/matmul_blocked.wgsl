// The register-blocked matmul: a workgroup of 16 x 16 invocations owns a 64 x 64 block
// of the output and walks k 16 at a time through workgroup memory; each invocation
// keeps a 4 x 4 block of sums in registers, at rows ly + 16 i and columns lx + 16 j
// (strided, so that neighbouring invocations read neighbouring words), and does 16
// multiply-adds per pair of workgroup-memory reads where the plain kernel does one.
// Workgroup (x, y, z) = (column block, row block, batch element).

const BM: u32 = 64u;
const BK: u32 = 16u;
// Tiles are stored k-major; rows are padded by one word against bank conflicts.
var<workgroup> tile_a: array<array<f32, 65>, 16>;
var<workgroup> tile_b: array<array<f32, 65>, 16>;

@compute @workgroup_size(16, 16, 1)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let bi = wg.z;
    let row0 = wg.y * BM;
    let col0 = wg.x * BM;
    let t = lid.y * 16u + lid.x;
    let trans_a = (p.flags & 1u) != 0u;
    let trans_b = (p.flags & 2u) != 0u;
    var acc: array<array<f32, 4>, 4>;
    var ra: array<f32, 4>;
    var rb: array<f32, 4>;
    let tiles = (p.k + BK - 1u) / BK;
    for (var kt = 0u; kt < tiles; kt++) {
        let k0 = kt * BK;
        // 1024 values of each tile, 4 per invocation; consecutive invocations load
        // consecutive addresses of whichever layout the operand is stored in.
        for (var e = 0u; e < 4u; e++) {
            let idx = t + 256u * e;
            let ar = select(idx / BK, idx % BM, trans_a);
            let ak = select(idx % BK, idx / BM, trans_a);
            tile_a[ak][ar] = load_a(bi, row0 + ar, k0 + ak);
            let bc = select(idx % BM, idx / BK, trans_b);
            let bk = select(idx / BM, idx % BK, trans_b);
            tile_b[bk][bc] = load_b(bi, k0 + bk, col0 + bc);
        }
        workgroupBarrier();
        for (var kk = 0u; kk < BK; kk++) {
            for (var i = 0u; i < 4u; i++) {
                ra[i] = tile_a[kk][lid.y + 16u * i];
                rb[i] = tile_b[kk][lid.x + 16u * i];
            }
            for (var i = 0u; i < 4u; i++) {
                for (var j = 0u; j < 4u; j++) {
                    acc[i][j] = fma(ra[i], rb[j], acc[i][j]);
                }
            }
        }
        workgroupBarrier();
    }
    for (var i = 0u; i < 4u; i++) {
        for (var j = 0u; j < 4u; j++) {
            store(bi, row0 + lid.y + 16u * i, col0 + lid.x + 16u * j, acc[i][j]);
        }
    }
}
