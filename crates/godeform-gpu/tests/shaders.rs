//! Every WGSL kernel parses and validates with naga's default capabilities, so a kernel
//! that used f16 or any other optional feature would fail here; the kernels marked as
//! needing subgroups validate with that capability alone, and fail without it.

#[test]
fn every_shader_validates_with_default_capabilities() {
    let sources = godeform_gpu::shader_sources();
    assert!(sources.len() >= 4);
    assert!(sources.iter().any(|(_, _, subgroups)| *subgroups));
    for (name, src, subgroups) in sources {
        let module = naga::front::wgsl::parse_str(&src)
            .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(&src)));
        let validate = |capabilities| {
            naga::valid::Validator::new(naga::valid::ValidationFlags::all(), capabilities)
                .subgroup_stages(naga::valid::ShaderStages::COMPUTE)
                .subgroup_operations(naga::valid::SubgroupOperationSet::all())
                .validate(&module)
                .map_err(Box::new)
        };
        let capabilities = if subgroups {
            naga::valid::Capabilities::SUBGROUP
        } else {
            naga::valid::Capabilities::default()
        };
        validate(capabilities).unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(&src)));
        if subgroups {
            assert!(
                validate(naga::valid::Capabilities::default()).is_err(),
                "{name} is marked as needing subgroups but validates without them"
            );
        }
        assert!(
            module.entry_points.iter().any(|e| e.name == "main"),
            "{name} has no main entry point"
        );
    }
}
