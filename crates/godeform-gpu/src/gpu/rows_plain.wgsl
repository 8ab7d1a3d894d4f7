// The plain ending of rows.wgsl: every reduction is a tree in workgroup memory, and the
// slot of an invocation is its local index.

fn reduce(value: f32, slot: u32, lane: u32, want_max: bool) -> f32 {
    return tree_reduce(value, slot, lane, want_max);
}

@compute @workgroup_size(256, 1, 1)
fn main(@builtin(workgroup_id) wg: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    rows_main(lid, wg.y * groups.x + wg.x);
}
