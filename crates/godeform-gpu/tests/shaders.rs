//! Every WGSL kernel parses and validates with naga's default capabilities, so a kernel
//! that used f16, subgroups or any other optional feature would fail here.

#[test]
fn every_shader_validates_with_default_capabilities() {
    let sources = godeform_gpu::shader_sources();
    assert!(sources.len() >= 4);
    for (name, src) in sources {
        let module = naga::front::wgsl::parse_str(&src)
            .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(&src)));
        let mut validator = naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::default(),
        );
        validator
            .validate(&module)
            .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(&src)));
        assert!(
            module.entry_points.iter().any(|e| e.name == "main"),
            "{name} has no main entry point"
        );
    }
}
