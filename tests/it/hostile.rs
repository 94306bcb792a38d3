//! Hostile but fair inputs: files that once crashed, hung, exhausted memory or were read from
//! outside what the user named. Each is a clean error naming the file (and the field), never a
//! panic, abort or hang. Tiny files sit in `tests/corpus/`; the rest are built here. The property
//! tests at the end mutate a valid `scene.json`, OBJ and GLB at random.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use grasphoi::geometry::save::{GlbPart, glb_bytes};
use grasphoi::geometry::{LoadOptions, LoadWarning, TriMesh, WindingNumber, load_mesh, load_mesh_bytes};
use grasphoi::io::{BundleError, SceneBundle};
use grasphoi::math::Vec3;

use crate::bundle::Fixture;
use crate::geometry::asset;

fn corpus(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/corpus").join(name)
}

/// A fresh scratch folder, removed on drop.
struct Scratch(PathBuf);

impl Scratch {
    fn new(tag: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("grasphoi-hostile-{tag}-{}", std::process::id()));
        std::fs::remove_dir_all(&dir).ok();
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        std::fs::remove_dir_all(&self.0).ok();
    }
}

/// Runs `grasphoi ARGS` and fails the test (after killing it) if it has not finished in `limit`:
/// a hang is a failure, not a stuck test run. Output goes through files, so nothing can block.
fn grasphoi(args: &[&std::ffi::OsStr], limit: Duration) -> Output {
    static RUNS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let scratch = Scratch::new(&format!("out-{}", RUNS.fetch_add(1, std::sync::atomic::Ordering::Relaxed)));
    let (out, err) = (scratch.0.join("stdout"), scratch.0.join("stderr"));
    let mut child = Command::new(env!("CARGO_BIN_EXE_grasphoi"))
        .args(args)
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&out).unwrap())
        .stderr(std::fs::File::create(&err).unwrap())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if start.elapsed() > limit {
            child.kill().ok();
            child.wait().ok();
            panic!("grasphoi {args:?} hung (killed after {limit:?})");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    Output { status, stdout: std::fs::read(&out).unwrap(), stderr: std::fs::read(&err).unwrap() }
}

/// Asserts a clean failure (exit code 1, no panic) whose message names `file`; returns stderr.
fn fails_naming(out: &Output, file: &str) -> String {
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(1), "a clean error (exit 1), got {:?}: {err}", out.status);
    assert!(!err.contains("panicked"), "{err}");
    assert!(err.contains(file), "the error names {file}: {err}");
    err
}

fn has(issues: &[(String, String, String)], file: &str, field: &str, text: &str) -> bool {
    issues.iter().any(|(f, fd, p)| f == file && fd == field && p.contains(text))
}

// 5. Payload sizes are checked against the header and the file before anything is allocated.

#[test]
fn a_depth_npy_claiming_40_gb_is_refused_without_allocating() {
    let f = Fixture::new("hostile-npy");
    std::fs::copy(corpus("depth_huge_header.npy"), f.dir.join("depth.npy")).unwrap();
    let issues = f.issues();
    assert!(has(&issues, "depth.npy", "depth", "[100000, 100000]"), "{issues:?}");
    assert!(has(&issues, "depth.npy", "depth", "40000000000 bytes of data), but 16 bytes"), "{issues:?}");
    // Read alone, with no camera to compare against: the header is checked against the file length.
    let err = grasphoi::io::read_depth(&corpus("depth_huge_header.npy")).unwrap_err();
    assert!(err.contains("40000000000 bytes") || err.contains("more than"), "{err}");
    let out = grasphoi(&["run".as_ref(), f.dir.as_os_str()], Duration::from_secs(60));
    fails_naming(&out, "depth.npy");
}

#[test]
fn an_npz_entry_claiming_40_gb_is_refused_without_allocating() {
    use std::io::Write as _;
    let scratch = Scratch::new("npz");
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let stored = zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    for name in grasphoi::body::SMPLH_NPZ_ARRAYS {
        zip.start_file(format!("{name}.npy"), stored).unwrap();
        zip.write_all(&std::fs::read(corpus("depth_huge_header.npy")).unwrap()).unwrap();
    }
    let path = scratch.0.join("smplh.npz");
    std::fs::write(&path, zip.finish().unwrap().into_inner()).unwrap();
    let err = grasphoi::body::BodyModel::load_smplh_npz(&path).unwrap_err().to_string();
    assert!(err.contains("smplh.npz") && err.contains("v_template") && err.contains("bytes"), "{err}");
}

// 6. glTF node cycles: a clear error in every loader and command, never a stack overflow.

#[test]
fn gltf_node_cycles_are_errors_in_every_loader() {
    for name in ["node_self_child.gltf", "node_two_cycle.gltf"] {
        let path = corpus(name);
        let e = load_mesh(&path, LoadOptions::default()).unwrap_err().to_string();
        assert!(e.contains(name) && e.contains("cycle"), "{e}");
        let e = grasphoi::body::load_gltf_skin(&path, &grasphoi::body::makehuman_name_map())
            .unwrap_err()
            .to_string();
        assert!(e.contains(name) && e.contains("cycle"), "{e}");
    }
    // A tree deeper than the bound is refused too (iteratively: no recursion to overflow).
    let depth = grasphoi::geometry::load::MAX_NODE_DEPTH + 10;
    let nodes: Vec<_> = (0..depth).map(|i| serde_json::json!({ "children": [i + 1] })).collect();
    let mut nodes = nodes;
    nodes.push(serde_json::json!({}));
    let deep =
        serde_json::json!({ "asset": { "version": "2.0" }, "nodes": nodes, "scenes": [{ "nodes": [0] }] });
    let bytes = serde_json::to_vec(&deep).unwrap();
    let e = load_mesh_bytes(&bytes, Path::new("deep.gltf"), LoadOptions::default()).unwrap_err().to_string();
    assert!(e.contains("deep.gltf") && e.contains("deeper"), "{e}");
}

#[test]
fn gltf_node_cycles_fail_cleanly_in_run_metrics_and_synth() {
    let cycle = corpus("node_self_child.gltf");
    let limit = Duration::from_secs(60);
    let out = grasphoi(
        &["metrics".as_ref(), cycle.as_os_str(), asset("robosuite_objects/can.obj").as_os_str()],
        limit,
    );
    fails_naming(&out, "node_self_child.gltf");
    let scratch = Scratch::new("synth-cycle");
    let target = scratch.0.join("scene");
    let out = grasphoi(
        &["synth".as_ref(), "--object".as_ref(), cycle.as_os_str(), "--out".as_ref(), target.as_os_str()],
        limit,
    );
    fails_naming(&out, "node_self_child.gltf");
    let f = Fixture::new("hostile-cycle");
    std::fs::copy(&cycle, f.dir.join("object.gltf")).unwrap();
    f.edit_manifest(|v| v["object"]["mesh"] = "object.gltf".into());
    let out = grasphoi(&["run".as_ref(), f.dir.as_os_str()], limit);
    let err = fails_naming(&out, "object.gltf");
    assert!(err.contains("object.mesh") && err.contains("cycle"), "{err}");
}

// 8. Non-regular files (FIFO, device, directory) are refused before they are opened.

fn mkfifo(path: &Path) {
    std::fs::remove_file(path).ok();
    let ok = Command::new("mkfifo").arg(path).status().unwrap();
    assert!(ok.success(), "mkfifo {}", path.display());
}

#[test]
fn fifos_devices_and_folders_as_inputs_are_refused_not_waited_on() {
    let limit = Duration::from_secs(60);
    for (file, field) in [
        ("image.png", "image"),
        ("mask.png", "object.mask"),
        ("depth.npy", "depth"),
        ("object.obj", "object.mesh"),
    ] {
        let f = Fixture::new(&format!("hostile-fifo-{field}"));
        mkfifo(&f.dir.join(file));
        let err = fails_naming(&grasphoi(&["run".as_ref(), f.dir.as_os_str()], limit), file);
        assert!(err.contains(field) && err.contains("not a regular file"), "{err}");
    }
    // A device behind a symbolic link, and a folder, in the image's place.
    let f = Fixture::new("hostile-device");
    std::fs::remove_file(f.dir.join("image.png")).unwrap();
    std::os::unix::fs::symlink("/dev/zero", f.dir.join("image.png")).unwrap();
    std::fs::remove_file(f.dir.join("mask.png")).unwrap();
    std::fs::create_dir(f.dir.join("mask.png")).unwrap();
    let issues = f.issues();
    assert!(has(&issues, "image.png", "image", "not a regular file"), "{issues:?}");
    assert!(has(&issues, "mask.png", "object.mask", "directory"), "{issues:?}");
    // The manifest itself and edits.json.
    let f = Fixture::new("hostile-fifo-manifest");
    mkfifo(&f.dir.join("scene.json"));
    fails_naming(&grasphoi(&["run".as_ref(), f.dir.as_os_str()], limit), "scene.json");
    let f = Fixture::new("hostile-fifo-edits");
    mkfifo(&f.dir.join("edits.json"));
    fails_naming(&grasphoi(&["run".as_ref(), f.dir.as_os_str()], limit), "edits.json");
    // A glTF whose external buffer is a FIFO.
    let scratch = Scratch::new("fifo-buffer");
    let gltf = scratch.0.join("mesh.gltf");
    std::fs::write(&gltf, r#"{"asset":{"version":"2.0"},"buffers":[{"uri":"data.bin","byteLength":4}]}"#)
        .unwrap();
    mkfifo(&scratch.0.join("data.bin"));
    let out = grasphoi(
        &["metrics".as_ref(), gltf.as_os_str(), asset("robosuite_objects/can.obj").as_os_str()],
        limit,
    );
    let err = fails_naming(&out, "mesh.gltf");
    assert!(err.contains("data.bin") && err.contains("not a regular file"), "{err}");
}

// 9. Image sizes come from the header, checked before decoding; decoding is bounded.

/// The bytes of a valid 8-bit greyscale PNG of `w × h` black pixels: one fixed-Huffman deflate
/// block of a literal 0 and maximal back-references (13 bits per 258 pixels), so a 20000 × 20000
/// image (400 MB decoded) is a 2.5 MB file.
fn black_png(w: u32, h: u32) -> Vec<u8> {
    struct Bits {
        out: Vec<u8>,
        acc: u64,
        n: u32,
    }
    impl Bits {
        /// `len` bits of `value`, least significant first (deflate's bit order for headers).
        fn put(&mut self, value: u64, len: u32) {
            self.acc |= value << self.n;
            self.n += len;
            while self.n >= 8 {
                self.out.push(self.acc as u8);
                self.acc >>= 8;
                self.n -= 8;
            }
        }
        /// A Huffman code, most significant bit first.
        fn code(&mut self, code: u64, len: u32) {
            let reversed = (0..len).fold(0, |r, i| r | (((code >> i) & 1) << (len - 1 - i)));
            self.put(reversed, len);
        }
    }
    let total = u64::from(h) * (u64::from(w) + 1); // a filter byte per row, all zero like the pixels
    let mut bits = Bits { out: vec![0x78, 0x01], acc: 0, n: 0 };
    bits.put(1, 1); // BFINAL
    bits.put(1, 2); // fixed Huffman
    let literal_zero = |b: &mut Bits| b.code(0x30, 8);
    literal_zero(&mut bits);
    let rest = total - 1;
    for _ in 0..rest % 258 {
        literal_zero(&mut bits);
    }
    for _ in 0..rest / 258 {
        bits.code(0xC5, 8); // length 258 (code 285)
        bits.code(0, 5); // distance 1
    }
    bits.code(0, 7); // end of block
    bits.put(0, 7);
    let mut zlib = bits.out;
    let adler = ((total % 65521) << 16) | 1;
    zlib.extend_from_slice(&(adler as u32).to_be_bytes());

    fn crc32(bytes: &[u8]) -> u32 {
        let mut crc = !0u32;
        for &b in bytes {
            crc ^= u32::from(b);
            for _ in 0..8 {
                crc = if crc & 1 != 0 { (crc >> 1) ^ 0xEDB8_8320 } else { crc >> 1 };
            }
        }
        !crc
    }
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut chunk = |kind: &[u8], data: &[u8]| {
        png.extend_from_slice(&(data.len() as u32).to_be_bytes());
        let mut body = kind.to_vec();
        body.extend_from_slice(data);
        png.extend_from_slice(&body);
        png.extend_from_slice(&crc32(&body).to_be_bytes());
    };
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&w.to_be_bytes());
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[8, 0, 0, 0, 0]);
    chunk(b"IHDR", &ihdr);
    chunk(b"IDAT", &zlib);
    chunk(b"IEND", &[]);
    png
}

#[test]
fn the_black_png_generator_makes_a_decodable_png() {
    let img = image::load_from_memory(&black_png(37, 5)).unwrap();
    assert_eq!((img.width(), img.height()), (37, 5));
    assert!(img.to_luma8().pixels().all(|p| p[0] == 0));
}

/// Peak resident memory of this process, bytes (`VmHWM`).
fn peak_rss() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap();
    let line = status.lines().find(|l| l.starts_with("VmHWM:")).unwrap();
    line.split_whitespace().nth(1).unwrap().parse::<u64>().unwrap() * 1024
}

/// Run in a child process by [`an_oversized_png_is_refused_from_its_header_in_little_memory`]:
/// loads the two bundles named by the environment and prints this process's peak memory.
#[test]
fn oversized_png_child() {
    let Ok(dirs) = std::env::var("GRASPHOI_HOSTILE_PNG_BUNDLES") else { return };
    for dir in dirs.split('\n') {
        let e = SceneBundle::load(dir).unwrap_err();
        println!("ERROR {}", e.to_string().replace('\n', " | "));
    }
    println!("PEAK {}", peak_rss());
}

#[test]
fn an_oversized_png_is_refused_from_its_header_in_little_memory() {
    let png = black_png(20000, 20000);
    assert!(png.len() < 3 << 20, "{} bytes", png.len());
    // The camera is 640×480 in one bundle, 20000×20000 in the other (and so itself too large).
    let small = Fixture::new("hostile-png-small");
    std::fs::write(small.dir.join("image.png"), &png).unwrap();
    let large = Fixture::new("hostile-png-large");
    std::fs::write(large.dir.join("image.png"), &png).unwrap();
    large.edit_manifest(|v| {
        v["camera"]["width"] = 20000.into();
        v["camera"]["height"] = 20000.into();
        v["camera"]["fx"] = 18000.0.into();
        v["camera"]["fy"] = 18000.0.into();
    });
    let issues = small.issues();
    assert!(has(&issues, "image.png", "image", "20000×20000 but camera"), "{issues:?}");
    let issues = large.issues();
    assert!(has(&issues, "scene.json", "camera.width", "more than"), "{issues:?}");
    assert!(has(&issues, "image.png", "image", "more than"), "{issues:?}");
    // Peak memory, measured in a fresh process that does nothing else.
    let out = Command::new(std::env::current_exe().unwrap())
        .args(["hostile::oversized_png_child", "--exact", "--nocapture", "--test-threads", "1"])
        .env("GRASPHOI_HOSTILE_PNG_BUNDLES", format!("{}\n{}", small.dir.display(), large.dir.display()))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(text.matches("ERROR invalid scene bundle").count(), 2, "{text}");
    let peak: u64 = text.lines().find_map(|l| l.strip_prefix("PEAK ")).unwrap().parse().unwrap();
    assert!(peak < 200 << 20, "peak memory {} MB", peak >> 20);
}

// 13. Finite but absurd numbers fail up front, naming file and field, all at once.

#[test]
fn absurd_numbers_are_refused_up_front_with_their_fields() {
    let f = Fixture::new("hostile-absurd");
    f.edit_manifest(|v| {
        v["camera"]["fx"] = 1e308.into();
        v["camera"]["cy"] = (-1e9).into();
        v["object"]["pose_init"]["scale"] = 1e30.into();
        v["object"]["pose_init"]["translation"] = serde_json::json!([0.0, 0.0, 5000.0]);
        v["body"]["transl"] = serde_json::json!([1e200, 0.0, 0.0]);
        v["body"]["betas"] = serde_json::json!([1e30]);
        v["body"]["global_orient"] = serde_json::json!([1e30, 0.0, 0.0]);
        v["hands"][0]["box"] = serde_json::json!([0, 0, 1e12, 100]);
        v["hands"][0]["keypoints_2d"][3] = serde_json::json!([400, 300, 7.5]);
    });
    let issues = f.issues();
    for (field, text) in [
        ("camera.fx", "focal length"),
        ("camera.cy", "pixel y"),
        ("object.pose_init.scale", "object scale"),
        ("object.pose_init.translation", "within 1000 m"),
        ("body.transl", "within 1000 m"),
        ("body.betas", "shape coefficient"),
        ("body.global_orient", "axis-angle"),
        ("hands[0].box[2]", "pixel x"),
        ("hands[0].keypoints_2d[3][2]", "confidence"),
    ] {
        assert!(has(&issues, "scene.json", field, text), "{field}: {issues:?}");
    }
}

#[test]
fn an_absurd_seat_n_in_edits_json_fails_at_once_naming_the_field() {
    let f = Fixture::new("hostile-edits");
    std::fs::write(
        f.dir.join("edits.json"),
        r#"{ "generator": "grasphoi", "format": 1,
            "object_edit": { "rotation_xyzw": [0, 0, 0, 1], "translation_m": [0, 0, 0] }, "seat_n": 1e300 }"#,
    )
    .unwrap();
    let start = Instant::now();
    let out = grasphoi(&["run".as_ref(), f.dir.as_os_str()], Duration::from_secs(60));
    let err = fails_naming(&out, "edits.json");
    assert!(err.contains("seat_n") && err.contains("1e300"), "{err}");
    assert!(start.elapsed() < Duration::from_secs(30), "refused before any stage runs");
}

// 14. Nothing is read from outside the bundle or the glTF's folder.

#[test]
fn manifest_paths_that_leave_the_bundle_are_refused() {
    let f = Fixture::new("hostile-escape");
    f.edit_manifest(|v| {
        v["image"] = "../image.png".into();
        v["depth"] = "/etc/passwd".into();
        v["object"]["mesh"] = "sub/../../object.obj".into();
        v["object"]["mask"] = "".into();
    });
    let issues = f.issues();
    assert!(has(&issues, "scene.json", "image", "inside the bundle"), "{issues:?}");
    assert!(has(&issues, "scene.json", "depth", "absolute"), "{issues:?}");
    assert!(has(&issues, "scene.json", "object.mesh", ".."), "{issues:?}");
    assert!(has(&issues, "scene.json", "object.mask", "names no file"), "{issues:?}");
    // Nothing was opened: every issue is about the manifest.
    assert!(issues.iter().all(|(file, _, _)| file == "scene.json"), "{issues:?}");
    // Paths inside the bundle, with `./` and subfolders, are fine.
    let f = Fixture::new("hostile-subdir");
    std::fs::create_dir(f.dir.join("meshes")).unwrap();
    std::fs::rename(f.dir.join("object.obj"), f.dir.join("meshes/object.obj")).unwrap();
    f.edit_manifest(|v| v["object"]["mesh"] = "./meshes/object.obj".into());
    SceneBundle::load(&f.dir).unwrap_or_else(|e| panic!("{e}"));
}

/// A glTF of one triangle whose buffer has the URI `uri`.
fn triangle_gltf(uri: &str) -> String {
    serde_json::json!({
        "asset": { "version": "2.0" },
        "buffers": [{ "uri": uri, "byteLength": 36 }],
        "bufferViews": [{ "buffer": 0, "byteLength": 36 }],
        "accessors": [{ "bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
                        "min": [0, 0, 0], "max": [1, 1, 0] }],
        "meshes": [{ "primitives": [{ "attributes": { "POSITION": 0 } }] }],
        "nodes": [{ "mesh": 0 }],
        "scenes": [{ "nodes": [0] }]
    })
    .to_string()
}

#[test]
fn gltf_buffer_uris_must_stay_in_the_gltf_folder() {
    let scratch = Scratch::new("uris");
    let triangle: Vec<u8> =
        [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0].iter().flat_map(|v| v.to_le_bytes()).collect();
    let inner = scratch.0.join("inner");
    std::fs::create_dir_all(&inner).unwrap();
    std::fs::write(inner.join("tri.bin"), &triangle).unwrap();
    std::fs::write(scratch.0.join("outside.bin"), &triangle).unwrap();
    let load = |uri: &str| {
        let path = inner.join("mesh.gltf");
        std::fs::write(&path, triangle_gltf(uri)).unwrap();
        load_mesh(&path, LoadOptions::default())
    };
    assert_eq!(load("tri.bin").unwrap().num_triangles(), 1);
    assert_eq!(load("./tri%2Ebin").unwrap().num_triangles(), 1, "percent-encoded names decode");
    let outside = scratch.0.join("outside.bin");
    for (uri, text) in [
        ("/etc/passwd", "absolute"),
        ("../outside.bin", ".."),
        (outside.to_str().unwrap(), "absolute"),
        ("file:///etc/passwd", "URI"),
        ("https://example.com/x.bin", "URI"),
        ("%FF%FE.bin", "UTF-8"),
    ] {
        let e = load(uri).unwrap_err().to_string();
        assert!(e.contains("mesh.gltf") && e.contains(text), "{uri}: {e}");
    }
    // data: URIs are fine.
    let data = format!("data:application/octet-stream;base64,{}", base64_encode(&triangle));
    assert_eq!(load(&data).unwrap().num_triangles(), 1);
}

#[test]
fn accessors_that_would_break_the_gltf_reader_are_errors() {
    let triangle: Vec<u8> =
        [0.0f32, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0].iter().flat_map(|v| v.to_le_bytes()).collect();
    let data = format!("data:application/octet-stream;base64,{}", base64_encode(&triangle));
    let valid: serde_json::Value = serde_json::from_str(&triangle_gltf(&data)).unwrap();
    let load = |edit: &dyn Fn(&mut serde_json::Value)| {
        let mut v = valid.clone();
        edit(&mut v);
        load_mesh_bytes(&serde_json::to_vec(&v).unwrap(), Path::new("broken.gltf"), LoadOptions::default())
    };
    assert_eq!(load(&|_| {}).unwrap().num_triangles(), 1);
    type JsonEdit<'a> = &'a dyn Fn(&mut serde_json::Value);
    let cases: [(&str, JsonEdit<'_>); 8] = [
        ("POSITION is accessor 99", &|v| {
            v["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = 99.into()
        }),
        ("expected Vec3", &|v| v["accessors"][0]["type"] = "VEC2".into()),
        ("expected Vec3", &|v| v["accessors"][0]["componentType"] = 5121.into()),
        ("no elements", &|v| v["accessors"][0]["count"] = 0.into()),
        ("run past", &|v| v["accessors"][0]["count"] = 4.into()),
        ("run past", &|v| v["accessors"][0]["byteOffset"] = 4.into()),
        ("run past", &|v| v["accessors"][0]["count"] = u64::from(u32::MAX).into()),
        ("runs past", &|v| v["bufferViews"][0]["byteOffset"] = 8.into()),
    ];
    for (text, edit) in cases {
        let e = load(edit).unwrap_err().to_string();
        assert!(e.contains("broken.gltf") && e.contains(text), "{text}: {e}");
    }
    // Indices of a float type, and indices past the vertices.
    let indexed = |component: u32, index: u32| {
        let triangle = triangle.clone();
        move |v: &mut serde_json::Value| {
            let bytes: Vec<u8> = [0u32, 1, index].iter().flat_map(|i| i.to_le_bytes()).collect();
            let mut all = triangle.clone();
            all.extend_from_slice(&bytes);
            v["buffers"][0] = serde_json::json!({ "uri": format!("data:application/octet-stream;base64,{}", base64_encode(&all)), "byteLength": 48 });
            v["bufferViews"] = serde_json::json!([{ "buffer": 0, "byteLength": 36 }, { "buffer": 0, "byteOffset": 36, "byteLength": 12 }]);
            v["accessors"].as_array_mut().unwrap().push(
                serde_json::json!({ "bufferView": 1, "componentType": component, "count": 3, "type": "SCALAR" }),
            );
            v["meshes"][0]["primitives"][0]["indices"] = 1.into();
        }
    };
    assert_eq!(load(&indexed(5125, 2)).unwrap().num_triangles(), 1);
    let e = load(&indexed(5126, 2)).unwrap_err().to_string();
    assert!(e.contains("indices") && e.contains("expected Scalar"), "{e}");
    let e = load(&indexed(5125, 7)).unwrap_err().to_string();
    assert!(e.contains("index 7 is past its 3 vertices"), "{e}");
}

fn base64_encode(bytes: &[u8]) -> String {
    const TABLE: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::new();
    for chunk in bytes.chunks(3) {
        let b = [chunk[0], *chunk.get(1).unwrap_or(&0), *chunk.get(2).unwrap_or(&0)];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for k in 0..4 {
            if k <= chunk.len() {
                out.push(TABLE[((n >> (18 - 6 * k)) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

// 15. Masks at their bit depth; meshes without area; inside-out meshes; BOMs; error chains.

#[test]
fn masks_are_read_at_their_own_bit_depth() {
    let (w, h) = (640, 480);
    let inside = |x: u32, y: u32| (400..450).contains(&x) && (300..350).contains(&y);
    let f = Fixture::new("hostile-mask16");
    let path = f.dir.join("mask.png");
    let check = |what: &str| {
        let b = SceneBundle::load(&f.dir).unwrap_or_else(|e| panic!("{what}: {e}"));
        assert_eq!(b.object_mask.count(), 50 * 50, "{what}");
    };
    image::ImageBuffer::<image::Luma<u16>, _>::from_fn(w, h, |x, y| image::Luma([u16::from(inside(x, y))]))
        .save(&path)
        .unwrap();
    check("16-bit grey of 1s");
    image::ImageBuffer::<image::LumaA<u16>, _>::from_fn(w, h, |x, y| {
        image::LumaA([u16::from(inside(x, y)), 65535])
    })
    .save(&path)
    .unwrap();
    check("16-bit grey-alpha");
    image::ImageBuffer::<image::Rgb<u16>, _>::from_fn(w, h, |x, y| {
        image::Rgb([0, 0, u16::from(inside(x, y))])
    })
    .save(&path)
    .unwrap();
    check("16-bit RGB, blue 1");
    image::RgbaImage::from_fn(w, h, |x, y| image::Rgba([u8::from(inside(x, y)), 0, 0, 255]))
        .save(&path)
        .unwrap();
    check("8-bit RGBA, red 1");
    image::GrayAlphaImage::from_fn(w, h, |x, y| image::LumaA([u8::from(inside(x, y)) * 255, 0]))
        .save(&path)
        .unwrap();
    check("8-bit grey-alpha, alpha ignored");
}

#[test]
fn meshes_without_area_are_refused_and_inside_out_ones_are_flipped() {
    let e = load_mesh(corpus("collinear.obj"), LoadOptions::default()).unwrap_err().to_string();
    assert!(e.contains("collinear.obj") && e.contains("positive area"), "{e}");
    let path = corpus("inside_out_cube.obj");
    let raw = load_mesh(&path, LoadOptions { weld: false }).unwrap();
    assert!(raw.signed_volume() > 0.0, "flipped on load even without welding");
    let (mesh, warnings) =
        grasphoi::geometry::load_mesh_with_warnings(&path, LoadOptions::default()).unwrap();
    assert!((mesh.signed_volume() - 1.0).abs() < 1e-6, "volume {}", mesh.signed_volume());
    assert!(
        matches!(&warnings[..], [LoadWarning::FlippedInsideOut { volume, .. }] if *volume < 0.0),
        "{warnings:?}"
    );
    // The inside test holds: the centre is inside, a point beyond a face is not.
    let w = WindingNumber::new(&mesh);
    assert!(w.is_inside(Vec3::splat(0.5)) && !w.is_inside(Vec3::new(0.5, 0.5, 1.5)));
    // An open mesh (the hand) is never flipped, whatever its volume.
    let (_, warnings) = grasphoi::geometry::load_mesh_with_warnings(
        asset("makehuman_cc0/makehuman_hand_right.glb"),
        LoadOptions::default(),
    )
    .unwrap();
    assert!(warnings.is_empty());
    // In a bundle the warning is kept with its file and field.
    let f = Fixture::new("hostile-inside-out");
    std::fs::copy(&path, f.dir.join("object.obj")).unwrap();
    let b = SceneBundle::load(&f.dir).unwrap_or_else(|e| panic!("{e}"));
    assert!(b.object_mesh.signed_volume() > 0.0);
    assert!(
        b.warnings.iter().any(|w| w.field == "object.mesh" && w.problem.contains("inside out")),
        "{:?}",
        b.warnings
    );
    let _: &TriMesh = &b.object_mesh;
}

#[test]
fn json_with_a_byte_order_mark_loads() {
    let f = Fixture::new("hostile-bom");
    let text = std::fs::read_to_string(f.dir.join("scene.json")).unwrap();
    std::fs::write(f.dir.join("scene.json"), format!("\u{feff}{text}")).unwrap();
    SceneBundle::load(&f.dir).unwrap_or_else(|e| panic!("{e}"));
}

#[test]
fn error_causes_print_once() {
    let scratch = Scratch::new("chain");
    let missing = scratch.0.join("missing.glb");
    let out = grasphoi(
        &["metrics".as_ref(), missing.as_os_str(), asset("robosuite_objects/can.obj").as_os_str()],
        Duration::from_secs(60),
    );
    let err = fails_naming(&out, "missing.glb");
    assert_eq!(err.matches("No such file").count(), 1, "{err}");
}

// Property tests: random edits of valid inputs never panic, and every error names a file.

mod properties {
    use super::*;
    use proptest::prelude::*;
    use proptest::test_runner::{Config, RngSeed};

    /// `cases` cases (`PROPTEST_CASES` asks for more, for a deeper run by hand) from a fixed seed
    /// (reproducible runs) unless `PROPTEST_RNG_SEED` asks for another; no regression files are
    /// written into the source tree.
    fn config(cases: u32) -> Config {
        let base = Config::default();
        let rng_seed = match base.rng_seed {
            RngSeed::Random => RngSeed::Fixed(0x6a61_7370),
            seed => seed,
        };
        let cases = std::env::var("PROPTEST_CASES").ok().and_then(|n| n.parse().ok()).unwrap_or(cases);
        Config { cases, rng_seed, failure_persistence: None, ..base }
    }

    /// One edit of a JSON document: which node (`at`, modulo the node count), what to do
    /// (`op`) and a parameter.
    type Edit = (u32, u8, u64);

    fn edits() -> impl Strategy<Value = Vec<Edit>> {
        prop::collection::vec((any::<u32>(), 0u8..10, any::<u64>()), 1..4)
    }

    /// Every node's path from the root (object keys and array indices).
    fn paths(
        v: &serde_json::Value,
        prefix: &mut Vec<serde_json::Value>,
        out: &mut Vec<Vec<serde_json::Value>>,
    ) {
        match v {
            serde_json::Value::Object(map) => {
                for (k, child) in map {
                    prefix.push(k.clone().into());
                    out.push(prefix.clone());
                    paths(child, prefix, out);
                    prefix.pop();
                }
            }
            serde_json::Value::Array(items) => {
                for (i, child) in items.iter().enumerate().take(64) {
                    prefix.push(i.into());
                    out.push(prefix.clone());
                    paths(child, prefix, out);
                    prefix.pop();
                }
            }
            _ => {}
        }
    }

    fn node<'a>(
        root: &'a mut serde_json::Value,
        path: &[serde_json::Value],
    ) -> Option<&'a mut serde_json::Value> {
        path.iter().try_fold(root, |v, key| match key {
            serde_json::Value::String(k) => v.get_mut(k.as_str()),
            serde_json::Value::Number(i) => v.get_mut(i.as_u64()? as usize),
            _ => None,
        })
    }

    /// Marks a value to be written as a bare `NaN` (what Python's json writes).
    const NAN_MARK: &str = "__grasphoi_nan__";

    fn apply(root: &mut serde_json::Value, edits: &[Edit]) {
        use serde_json::json;
        for &(at, op, p) in edits {
            let mut all = Vec::new();
            paths(root, &mut Vec::new(), &mut all);
            let Some(path) = all.get(at as usize % all.len().max(1)).cloned() else { return };
            if op == 2 {
                let (last, parent) = path.split_last().unwrap();
                match (node(root, parent), last) {
                    (Some(serde_json::Value::Object(m)), serde_json::Value::String(k)) => {
                        m.remove(k);
                    }
                    (Some(serde_json::Value::Array(a)), serde_json::Value::Number(i)) => {
                        a.remove(i.as_u64().unwrap() as usize);
                    }
                    _ => {}
                }
                continue;
            }
            let other = all[(p as usize) % all.len()].clone();
            let other_value = node(root, &other).cloned();
            let Some(v) = node(root, &path) else { continue };
            let numbers = [
                json!(1e308),
                json!(-1e308),
                json!(0),
                json!(-1),
                json!(1e-308),
                json!(4294967296u64),
                json!(u64::MAX),
                json!(1e30),
                json!(9007199254740993u64),
                json!(0.5),
            ];
            let strings = [
                "NaN",
                "Infinity",
                "",
                "../../etc/passwd",
                "/etc/passwd",
                "file:///etc/passwd",
                "%FF%FE",
                "data:application/octet-stream;base64,AAAA",
                "builtin:makehuman",
                "x.glb",
            ];
            *v = match op {
                0 => numbers[(p % 10) as usize].clone(),
                1 => json!(strings[(p % 10) as usize]),
                3 => [json!(null), json!(true), json!({}), json!([]), json!("x")][(p % 5) as usize].clone(),
                4 => {
                    let item = v.as_array().and_then(|a| a.first().cloned()).unwrap_or_else(|| v.clone());
                    serde_json::Value::Array(vec![item; 100 + (p % 20_000) as usize])
                }
                5 => match &*v {
                    serde_json::Value::Number(n) => json!(n.as_f64().unwrap_or(1.0) * 1e12),
                    other => other.clone(),
                },
                6 => json!(NAN_MARK),
                7 => other_value.unwrap_or(json!(null)),
                8 => json!((p % 100_000) as f64 - 50_000.0),
                _ => json!([[0.0, 0.0, 0.0]]),
            };
        }
    }

    fn to_text(v: &serde_json::Value, bom: bool) -> String {
        let text = serde_json::to_string_pretty(v).unwrap().replace(&format!("\"{NAN_MARK}\""), "NaN");
        if bom { format!("\u{feff}{text}") } else { text }
    }

    #[test]
    fn mutated_manifests_never_panic_and_every_error_names_a_file() {
        let f = Fixture::new("prop-manifest");
        let manifest = f.dir.join("scene.json");
        let valid: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&manifest).unwrap()).unwrap();
        let mut runner = proptest::test_runner::TestRunner::new(config(96));
        runner
            .run(&(edits(), any::<bool>()), |(edits, bom)| {
                let mut v = valid.clone();
                apply(&mut v, &edits);
                std::fs::write(&manifest, to_text(&v, bom)).unwrap();
                match SceneBundle::load(&f.dir) {
                    Ok(_) => {}
                    Err(BundleError::Invalid(issues)) => {
                        prop_assert!(!issues.is_empty());
                        let text = BundleError::Invalid(issues.clone()).to_string();
                        for issue in &issues {
                            prop_assert!(
                                issue.file.starts_with(&f.dir),
                                "{} is outside the bundle",
                                issue.file.display()
                            );
                            prop_assert!(text.contains(&issue.file.display().to_string()));
                        }
                    }
                    Err(e) => prop_assert!(false, "unexpected {e}"),
                }
                Ok(())
            })
            .unwrap();
    }

    const CUBE_OBJ: &str = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nv 0 0 1\nv 1 0 1\nv 0 1 1\nv 1 1 1\n\
        f 1 3 4\nf 1 4 2\nf 5 6 8\nf 5 8 7\nf 1 2 6\nf 1 6 5\nf 3 7 8\nf 3 8 4\nf 1 5 7\nf 1 7 3\n\
        f 2 4 8\nf 2 8 6\n";

    /// One edit of a text or binary file.
    fn mutate_bytes(bytes: &mut Vec<u8>, edits: &[Edit]) {
        let tokens: [&[u8]; 12] = [
            b"nan",
            b"inf",
            b"-1",
            b"0",
            b"1e39",
            b"4294967296",
            b"99999999999999999999",
            b"f 1 2 99999\n",
            b"f 0 0 0\n",
            b"mtllib /etc/passwd\n",
            b"v 1e38 1e38 1e38\n",
            b"\n",
        ];
        for &(at, op, p) in edits {
            let i = if bytes.is_empty() { 0 } else { at as usize % bytes.len() };
            match op % 5 {
                0 => {
                    if let Some(b) = bytes.get_mut(i) {
                        *b ^= 1 << (p % 8);
                    }
                }
                1 => bytes.truncate(i),
                2 => {
                    let t = tokens[(p % 12) as usize];
                    bytes.splice(i..i, t.iter().copied()).for_each(drop);
                }
                3 => {
                    let end = (i + (p % 16) as usize).min(bytes.len());
                    bytes.drain(i..end);
                }
                _ => {
                    if let Some(b) = bytes.get_mut(i) {
                        *b = p as u8;
                    }
                }
            }
        }
    }

    fn check_mesh(
        result: Result<TriMesh, grasphoi::geometry::LoadError>,
        name: &str,
    ) -> Result<(), TestCaseError> {
        match result {
            Ok(mesh) => prop_assert!(mesh.sanity_check().is_ok()),
            Err(e) => prop_assert!(e.to_string().contains(name), "{e}"),
        }
        Ok(())
    }

    #[test]
    fn mutated_and_random_obj_files_never_panic() {
        let mut runner = proptest::test_runner::TestRunner::new(config(128));
        runner
            .run(
                &(edits(), prop::collection::vec(any::<u8>(), 0..256), any::<bool>()),
                |(edits, random, use_random)| {
                    let mut bytes = if use_random { random } else { CUBE_OBJ.as_bytes().to_vec() };
                    mutate_bytes(&mut bytes, &edits);
                    check_mesh(
                        load_mesh_bytes(&bytes, Path::new("hostile.obj"), LoadOptions::default()),
                        "hostile.obj",
                    )
                },
            )
            .unwrap();
    }

    /// Splits a GLB into its JSON and binary chunks.
    fn glb_parts(bytes: &[u8]) -> (serde_json::Value, Vec<u8>) {
        let glb = gltf::binary::Glb::from_slice(bytes).unwrap();
        (serde_json::from_slice(&glb.json).unwrap(), glb.bin.map(|b| b.into_owned()).unwrap_or_default())
    }

    fn glb_from(json: &serde_json::Value, bin: &[u8]) -> Vec<u8> {
        let glb = gltf::binary::Glb {
            header: gltf::binary::Header { magic: *b"glTF", version: 2, length: 0 },
            json: serde_json::to_vec(json).unwrap().into(),
            bin: Some(bin.to_vec().into()),
        };
        glb.to_vec().unwrap()
    }

    #[test]
    fn mutated_and_random_glb_files_never_panic_or_read_elsewhere() {
        let cube = TriMesh::cuboid(Vec3::ZERO, Vec3::ONE);
        let valid = glb_bytes(&[GlbPart { name: "cube", mesh: &cube, colour: [1.0; 4] }]).unwrap();
        let (json, bin) = glb_parts(&valid);
        let scratch = Scratch::new("prop-glb");
        let path = scratch.0.join("hostile.glb");
        let mut runner = proptest::test_runner::TestRunner::new(config(128));
        runner
            .run(&(edits(), prop::collection::vec(any::<u8>(), 0..256), 0u8..3), |(edits, random, kind)| {
                let bytes = match kind {
                    0 => {
                        let mut v = json.clone();
                        apply(&mut v, &edits);
                        glb_from(&v, &bin)
                    }
                    1 => {
                        let mut b = valid.clone();
                        mutate_bytes(&mut b, &edits);
                        b
                    }
                    _ => {
                        let mut b = b"glTF\x02\x00\x00\x00".to_vec();
                        b.extend(random);
                        b
                    }
                };
                std::fs::write(&path, &bytes).unwrap();
                check_mesh(load_mesh(&path, LoadOptions::default()), "hostile.glb")?;
                check_mesh(
                    load_mesh_bytes(&bytes, Path::new("hostile.glb"), LoadOptions::default()),
                    "hostile.glb",
                )
            })
            .unwrap();
    }
}
