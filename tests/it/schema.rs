//! The JSON Schema of `scene.json` (`docs/scene-bundle.schema.json`, printed by `grasphoi
//! schema`): it accepts the documented example and every bundle the tests write, names exactly the
//! fields the manifest types have, and rejects what the loader rejects by shape.
//!
//! The validator here covers the keywords the schema uses (draft 2020-12's `type`, `const`,
//! `enum`, `properties`, `required`, `additionalProperties`, `items`, `prefixItems`, `minItems`,
//! `maxItems`, numeric bounds, `minLength`, local `$ref`) and fails on any other keyword, so the
//! schema cannot grow a constraint that these tests silently skip. The JSON Schema crates pull in
//! a URL/IDNA or regex stack of about a hundred crates for this; the schema is also valid for the
//! standard validators (checked with Python's `jsonschema` against the same documents).

use std::path::{Path, PathBuf};
use std::process::Command;

use grasphoi::io::SceneBundle;
use serde_json::Value;

const ANNOTATIONS: [&str; 6] = ["$schema", "$id", "title", "description", "default", "$defs"];

fn schema_file() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/scene-bundle.schema.json")
}

fn schema() -> Value {
    serde_json::from_str(&std::fs::read_to_string(schema_file()).unwrap()).unwrap()
}

/// The problems of `value` against `schema` (empty: valid), each as `path: what`.
pub(crate) fn violations(value: &Value) -> Vec<String> {
    let root = schema();
    let mut out = Vec::new();
    check(&root, &root, value, "", &mut out);
    out
}

/// Panics with every violation when the manifest at `path` does not validate.
pub(crate) fn assert_valid_manifest(path: &Path) {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let value: Value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let problems = violations(&value);
    assert!(problems.is_empty(), "{} does not match the schema:\n{}", path.display(), problems.join("\n"));
}

fn resolve<'a>(root: &'a Value, reference: &str) -> &'a Value {
    let pointer = reference.strip_prefix('#').unwrap_or_else(|| panic!("only local $ref: {reference}"));
    root.pointer(pointer).unwrap_or_else(|| panic!("unresolved $ref {reference}"))
}

fn type_matches(name: &str, value: &Value) -> bool {
    match name {
        "object" => value.is_object(),
        "array" => value.is_array(),
        "string" => value.is_string(),
        "boolean" => value.is_boolean(),
        "number" => value.is_number(),
        "integer" => value.as_f64().is_some_and(|x| x.fract() == 0.0),
        "null" => value.is_null(),
        other => panic!("unknown type {other}"),
    }
}

fn check(root: &Value, schema: &Value, value: &Value, at: &str, out: &mut Vec<String>) {
    let schema = schema.as_object().unwrap_or_else(|| panic!("a schema at {at} is not an object"));
    for (keyword, rule) in schema {
        match keyword.as_str() {
            k if ANNOTATIONS.contains(&k) => {}
            "$ref" => check(root, resolve(root, rule.as_str().unwrap()), value, at, out),
            "type" => {
                let names: Vec<&str> = match rule {
                    Value::String(s) => vec![s.as_str()],
                    Value::Array(list) => list.iter().map(|v| v.as_str().unwrap()).collect(),
                    _ => panic!("bad type at {at}"),
                };
                if !names.iter().any(|n| type_matches(n, value)) {
                    out.push(format!("{at}: expected {}, found {value}", names.join(" or ")));
                }
            }
            "const" if value != rule => out.push(format!("{at}: must be {rule}, found {value}")),
            "enum" if !rule.as_array().unwrap().contains(value) => {
                out.push(format!("{at}: must be one of {rule}, found {value}"));
            }
            "const" | "enum" => {}
            "properties" => {
                if let Some(object) = value.as_object() {
                    for (name, sub) in rule.as_object().unwrap() {
                        if let Some(v) = object.get(name) {
                            check(root, sub, v, &format!("{at}.{name}"), out);
                        }
                    }
                }
            }
            "required" => {
                if let Some(object) = value.as_object() {
                    for name in rule.as_array().unwrap() {
                        let name = name.as_str().unwrap();
                        if !object.contains_key(name) {
                            out.push(format!("{at}: missing required field {name}"));
                        }
                    }
                }
            }
            "additionalProperties" => {
                assert_eq!(rule, &Value::Bool(false), "only additionalProperties: false is used");
                if let Some(object) = value.as_object() {
                    let known = schema.get("properties").and_then(Value::as_object);
                    for name in object.keys() {
                        if !known.is_some_and(|k| k.contains_key(name)) {
                            out.push(format!("{at}: unknown field {name}"));
                        }
                    }
                }
            }
            "items" => {
                if let Some(list) = value.as_array() {
                    let skip = schema.get("prefixItems").and_then(Value::as_array).map_or(0, Vec::len);
                    for (i, v) in list.iter().enumerate().skip(skip) {
                        check(root, rule, v, &format!("{at}[{i}]"), out);
                    }
                }
            }
            "prefixItems" => {
                if let Some(list) = value.as_array() {
                    for (i, (sub, v)) in rule.as_array().unwrap().iter().zip(list).enumerate() {
                        check(root, sub, v, &format!("{at}[{i}]"), out);
                    }
                }
            }
            "minItems" | "maxItems" => {
                if let Some(list) = value.as_array() {
                    let bound = rule.as_u64().unwrap() as usize;
                    let ok = if keyword == "minItems" { list.len() >= bound } else { list.len() <= bound };
                    if !ok {
                        out.push(format!("{at}: {keyword} {bound}, found {} items", list.len()));
                    }
                }
            }
            "minimum" | "maximum" | "exclusiveMinimum" => {
                if let Some(x) = value.as_f64() {
                    let bound = rule.as_f64().unwrap();
                    let ok = match keyword.as_str() {
                        "minimum" => x >= bound,
                        "maximum" => x <= bound,
                        _ => x > bound,
                    };
                    if !ok {
                        out.push(format!("{at}: {keyword} {bound}, found {x}"));
                    }
                }
            }
            "minLength" => {
                if let Some(s) = value.as_str()
                    && s.chars().count() < rule.as_u64().unwrap() as usize
                {
                    out.push(format!("{at}: at least {rule} characters"));
                }
            }
            other => panic!("the schema uses {other:?} (at {at}), which this validator does not check"),
        }
    }
}

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("grasphoi-schema-{tag}-{}", std::process::id()));
    std::fs::remove_dir_all(&d).ok();
    d
}

#[test]
fn grasphoi_schema_prints_the_documented_schema() {
    let out = Command::new(env!("CARGO_BIN_EXE_grasphoi")).arg("schema").output().unwrap();
    assert!(out.status.success());
    assert_eq!(String::from_utf8(out.stdout).unwrap(), std::fs::read_to_string(schema_file()).unwrap());
    assert_eq!(schema()["$schema"], "https://json-schema.org/draft/2020-12/schema");
}

#[test]
fn the_documented_example_and_the_bundles_the_writers_make_validate() {
    let fixture = crate::bundle::Fixture::new("schema-example");
    assert_valid_manifest(&fixture.dir.join("scene.json"));

    // The synthetic writer with every hand choice and option, then saved again by `save_as`.
    let model = grasphoi::body::BodyModel::builtin_makehuman().unwrap();
    use grasphoi::synth::scene::{HandsChoice, SynthOptions};
    for (tag, hands, pose_init, amodal) in
        [("left", HandsChoice::Left, false, true), ("both", HandsChoice::Both, true, false)]
    {
        let noise = grasphoi::synth::noise::NoisePreset::Paper;
        let options = SynthOptions { object: "lemon".into(), seed: 2, hands, noise, pose_init, amodal };
        let scene = grasphoi::synth::scene::generate(&model, &options).unwrap();
        let dir = temp_dir(tag);
        grasphoi::synth::write::write_bundle(&scene, &model, &dir).unwrap();
        assert_valid_manifest(&dir.join("scene.json"));
        let saved = temp_dir(&format!("{tag}-saved"));
        SceneBundle::load(&dir).unwrap().save_as(&saved).unwrap();
        assert_valid_manifest(&saved.join("scene.json"));
        std::fs::remove_dir_all(&dir).ok();
        std::fs::remove_dir_all(&saved).ok();
    }

    // Every manifest checked into the tests, except the hostile corpus (invalid on purpose).
    let tests = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests");
    let mut stack = vec![tests.clone()];
    let mut seen = 0;
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() && path != tests.join("corpus") {
                stack.push(path);
            } else if path.file_name().is_some_and(|n| n == "scene.json") {
                assert_valid_manifest(&path);
                seen += 1;
            }
        }
    }
    eprintln!("{seen} checked-in manifests validate");
}

/// Every object key of `value`, as dotted paths with array indices dropped (`hands.mano.hand_pose`).
fn key_paths(value: &Value, at: &str, out: &mut std::collections::BTreeSet<String>) {
    match value {
        Value::Object(map) => {
            for (k, v) in map {
                let path = if at.is_empty() { k.clone() } else { format!("{at}.{k}") };
                out.insert(path.clone());
                key_paths(v, &path, out);
            }
        }
        Value::Array(list) => list.iter().for_each(|v| key_paths(v, at, out)),
        _ => {}
    }
}

/// Every property the schema names, as the same dotted paths (through `$ref`s and `items`).
fn schema_paths(root: &Value, schema: &Value, at: &str, out: &mut std::collections::BTreeSet<String>) {
    if let Some(r) = schema.get("$ref").and_then(Value::as_str) {
        return schema_paths(root, resolve(root, r), at, out);
    }
    if let Some(props) = schema.get("properties").and_then(Value::as_object) {
        for (k, sub) in props {
            let path = if at.is_empty() { k.clone() } else { format!("{at}.{k}") };
            out.insert(path.clone());
            schema_paths(root, sub, &path, out);
        }
    }
    for key in ["items", "prefixItems"] {
        match schema.get(key) {
            Some(Value::Array(list)) => list.iter().for_each(|s| schema_paths(root, s, at, out)),
            Some(s) => schema_paths(root, s, at, out),
            None => {}
        }
    }
}

#[test]
fn the_schema_names_exactly_the_fields_of_the_manifest_types() {
    use grasphoi::io::manifest::*;
    let pose = RigidPose {
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation: [0.0; 3],
        scale: 2.0,
    };
    let body = BodyEntry {
        model: BUILTIN_MAKEHUMAN.into(),
        global_orient: [0.0; 3],
        body_pose: vec![[0.0; 3]; 21],
        betas: vec![0.0],
        transl: [0.0, 0.0, 2.0],
    };
    let mano = ManoEntry { global_orient: [0.0; 3], hand_pose: vec![[0.0; 3]; 15] };
    // Each section name of the config, from the pipeline's own defaults.
    let config = serde_json::to_value(grasphoi::pipeline::PipelineConfig::default()).unwrap();
    let sections: serde_json::Map<String, Value> =
        config.as_object().unwrap().keys().map(|k| (k.clone(), Value::Object(Default::default()))).collect();
    let full = SceneManifest {
        format: FORMAT_V1.into(),
        image: "image.png".into(),
        camera: CameraIntrinsics { fx: 500.0, fy: 500.0, cx: 320.0, cy: 240.0, width: 640, height: 480 },
        depth: "depth.npy".into(),
        object: ObjectEntry {
            name: "mug".into(),
            mesh: "object.obj".into(),
            mask: "mask.png".into(),
            amodal_image: Some("amodal.png".into()),
            amodal_mask: Some("amodal_mask.png".into()),
            pose_init: Some(pose),
        },
        body: body.clone(),
        hands: vec![HandEntry {
            side: HandSide::Right,
            bbox: [1.0, 1.0, 20.0, 20.0],
            contact: true,
            object_box: Some([2.0, 2.0, 10.0, 10.0]),
            mano: mano.clone(),
            keypoints_2d: vec![[5.0, 5.0, 0.5]; 21],
        }],
        ground_truth: Some(GroundTruth {
            body: Some(body),
            hands: vec![GroundTruthHand { side: HandSide::Left, mano }],
            object: Some(GroundTruthObject { mesh: "gt/object.obj".into(), pose }),
            contact_hands: vec![HandSide::Right],
        }),
        config: Some(Value::Object(sections)),
    };
    let value = serde_json::to_value(&full).unwrap();
    assert!(violations(&value).is_empty(), "{:?}", violations(&value));
    let (mut written, mut described) = (Default::default(), Default::default());
    key_paths(&value, "", &mut written);
    let root = schema();
    schema_paths(&root, &root, "", &mut described);
    assert_eq!(written, described, "the schema and the manifest types name different fields");
}

#[test]
fn the_schema_rejects_what_the_loader_rejects_by_shape() {
    let fixture = crate::bundle::Fixture::new("schema-reject");
    let valid: Value =
        serde_json::from_str(&std::fs::read_to_string(fixture.dir.join("scene.json")).unwrap()).unwrap();
    type Edit = Box<dyn Fn(&mut Value)>;
    let cases: Vec<(&str, Edit, &str)> = vec![
        (
            "missing camera",
            Box::new(|v| drop(v.as_object_mut().unwrap().remove("camera"))),
            "missing required field camera",
        ),
        (
            "misspelt field",
            Box::new(|v| v["object"]["amodalmask"] = "m.png".into()),
            ".object: unknown field amodalmask",
        ),
        (
            "20 body joints",
            Box::new(|v| drop(v["body"]["body_pose"].as_array_mut().unwrap().pop())),
            ".body.body_pose: minItems 21",
        ),
        (
            "a confidence of 2",
            Box::new(|v| v["hands"][0]["keypoints_2d"][3][2] = 2.0.into()),
            ".hands[0].keypoints_2d[3][2]: maximum 1",
        ),
        (
            "a side that is not one",
            Box::new(|v| v["hands"][0]["side"] = "middle".into()),
            ".hands[0].side: must be one of",
        ),
        (
            "an integer width that is not",
            Box::new(|v| v["camera"]["width"] = 640.5.into()),
            ".camera.width: expected integer",
        ),
        (
            "an unknown config section",
            Box::new(|v| v["config"]["seating"] = serde_json::json!({})),
            ".config: unknown field seating",
        ),
    ];
    for (what, edit, expected) in cases {
        let mut v = valid.clone();
        edit(&mut v);
        let problems = violations(&v);
        assert!(
            problems.iter().any(|p| p.contains(expected)),
            "{what}: expected `{expected}` in {problems:?}"
        );
    }
}

#[test]
fn the_loader_warns_about_an_unknown_field_and_still_loads() {
    let fixture = crate::bundle::Fixture::new("schema-unknown");
    fixture.edit_manifest(|v| {
        v["object"]["amodalmask"] = "mask.png".into();
        v["hands"][0]["mano"]["shape"] = serde_json::json!([0.0]);
    });
    let bundle = SceneBundle::load(&fixture.dir).unwrap_or_else(|e| panic!("{e}"));
    let mut fields: Vec<&str> = bundle.warnings.iter().map(|w| w.field.as_str()).collect();
    fields.sort_unstable();
    assert_eq!(fields, ["hands[0].mano.shape", "object.amodalmask"], "{:?}", bundle.warnings);
    assert!(bundle.warnings.iter().all(|w| w.problem.contains("unknown field")));
}
