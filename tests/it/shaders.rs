//! Every `shaders/*.wgsl` parses and validates with naga, without a GPU.
//!
//! The directory is listed at test time, so a new shader is covered as soon as it exists.

use std::path::{Path, PathBuf};

fn wgsl_files() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("cannot list {}: {e}", dir.display()))
        .map(|entry| entry.expect("read a shaders/ entry").path())
        .filter(|path| path.extension().is_some_and(|ext| ext == "wgsl"))
        .collect();
    files.sort();
    files
}

/// The naga diagnostic for `source`, or `None` when it parses and validates.
fn validate_wgsl(path: &Path, source: &str) -> Option<String> {
    let shown = path.display().to_string();
    let module = match naga::front::wgsl::parse_str(source) {
        Ok(module) => module,
        Err(e) => {
            return Some(format!("parse error:\n{}", e.emit_to_string_with_path(source, &shown)));
        }
    };
    let mut validator =
        naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::all());
    validator
        .validate(&module)
        .err()
        .map(|e| format!("validation error:\n{}", e.emit_to_string_with_path(source, &shown)))
}

#[test]
fn every_wgsl_shader_validates() {
    let files = wgsl_files();
    assert!(!files.is_empty(), "no .wgsl files found in shaders/");
    let failures: Vec<String> = files
        .iter()
        .filter_map(|path| {
            let source = std::fs::read_to_string(path)
                .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
            validate_wgsl(path, &source).map(|error| format!("{}: {error}", path.display()))
        })
        .collect();
    assert!(
        failures.is_empty(),
        "{} of {} shaders are invalid:\n{}",
        failures.len(),
        files.len(),
        failures.join("\n")
    );
}

#[test]
fn validator_rejects_a_broken_shader() {
    // Guards the test above against passing vacuously: a type error must be reported.
    let broken = "@fragment fn fs_main() -> @location(0) vec4<f32> { return vec3<f32>(1.0); }";
    let error = validate_wgsl(Path::new("broken.wgsl"), broken);
    assert!(error.is_some(), "a shader returning the wrong type was accepted");
}

#[test]
fn renderer_shaders_have_the_entry_points_the_pipelines_use() {
    // The listing above validates whatever is there; this pins the files the renderers
    // `include_str!` and the entry points they name, so a renamed or missing one fails here
    // rather than at pipeline creation on a GPU.
    let expected: [(&str, &[(&str, naga::ShaderStage)]); 3] = [
        ("mesh.wgsl", &[("vs_main", naga::ShaderStage::Vertex), ("fs_main", naga::ShaderStage::Fragment)]),
        (
            "background.wgsl",
            &[("vs_main", naga::ShaderStage::Vertex), ("fs_main", naga::ShaderStage::Fragment)],
        ),
        (
            "overlay.wgsl",
            &[
                ("vs_line", naga::ShaderStage::Vertex),
                ("fs_line", naga::ShaderStage::Fragment),
                ("vs_point", naga::ShaderStage::Vertex),
                ("fs_point", naga::ShaderStage::Fragment),
            ],
        ),
    ];
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    for (file, entry_points) in expected {
        let path = dir.join(file);
        let source =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
        assert_eq!(validate_wgsl(&path, &source), None, "{file} does not validate");
        let module = naga::front::wgsl::parse_str(&source).expect("validated above");
        for &(name, stage) in entry_points {
            assert!(
                module.entry_points.iter().any(|e| e.name == name && e.stage == stage),
                "{file} has no {stage:?} entry point {name}"
            );
        }
    }
}
