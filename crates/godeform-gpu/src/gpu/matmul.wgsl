// The plain matmul: 16 x 16 tiles in workgroup memory, one output per invocation;
// workgroup (x, y, z) = (column tile, row tile, batch element). For products with
// fewer than 64 rows or columns, where the blocked kernel would leave most of its
// tile idle.

const TILE: u32 = 16u;
var<workgroup> tile_a: array<array<f32, 16>, 16>;
var<workgroup> tile_b: array<array<f32, 16>, 16>;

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
    store(bi, row, col, acc);
}
