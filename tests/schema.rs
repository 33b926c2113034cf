//! `softcut schema`: draft-07 JSON Schemas, committed in schema/ and never stale; the example
//! files carry the yaml-language-server modeline and validate against the schema with an
//! independent validator (the jsonschema crate).

use std::path::PathBuf;
use std::process::Command;

use serde_json::Value;
use softcut::plan::{self, SchemaKind};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn yaml_as_json(rel: &str) -> Value {
    let bytes = std::fs::read(root().join(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"));
    let tree = plan::yaml::parse(&bytes).unwrap_or_else(|e| panic!("{rel}: {e:?}"));
    plan::check::to_json(&tree)
}

#[test]
fn committed_schemas_are_current() {
    for kind in SchemaKind::ALL {
        let out = Command::new(env!("CARGO_BIN_EXE_softcut"))
            .args(["schema", "--kind", kind.name()])
            .output()
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(out.status.code(), Some(0));
        let printed: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}"));
        let file = root().join(format!("schema/{}.schema.json", kind.name()));
        let committed: Value =
            serde_json::from_str(&std::fs::read_to_string(&file).unwrap_or_default())
                .unwrap_or_else(|e| {
                    panic!(
                        "{}: {e}; regenerate with `softcut schema --kind {} > {}`",
                        file.display(),
                        kind.name(),
                        file.display()
                    )
                });
        assert!(
            printed == committed,
            "schema/{}.schema.json is stale: run `cargo run -- schema --kind {} > schema/{}.schema.json`",
            kind.name(),
            kind.name(),
            kind.name()
        );
        assert_eq!(
            printed["$schema"],
            "http://json-schema.org/draft-07/schema#"
        );
        assert!(
            jsonschema::draft7::meta::is_valid(&printed),
            "{} is not a valid draft-07 schema",
            kind.name()
        );
    }
    // Default kind is the plan.
    let out = Command::new(env!("CARGO_BIN_EXE_softcut"))
        .arg("schema")
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    let printed: Value = serde_json::from_slice(&out.stdout).unwrap_or_default();
    assert_eq!(printed, plan::schema_json(SchemaKind::Plan));
}

#[test]
fn example_files_validate_against_their_schema() {
    let files = [
        ("tasks/foam-block.yaml", SchemaKind::Plan),
        ("tasks/wave-slab.yaml", SchemaKind::Plan),
        ("calibrations/kuka-lwr4plus.yaml", SchemaKind::Robot),
        ("calibrations/cell.yaml", SchemaKind::Cell),
        ("calibrations/camera.yaml", SchemaKind::Camera),
        ("calibrations/force-sensor.yaml", SchemaKind::ForceSensor),
    ];
    for (rel, kind) in files {
        let text = std::fs::read_to_string(root().join(rel)).unwrap_or_default();
        let first = text.lines().next().unwrap_or_default();
        assert_eq!(
            first,
            format!(
                "# yaml-language-server: $schema=../schema/{}.schema.json",
                kind.name()
            ),
            "{rel}"
        );
        let schema = plan::schema_json(kind);
        let validator = jsonschema::draft7::new(&schema).unwrap_or_else(|e| panic!("{e}"));
        let instance = yaml_as_json(rel);
        let errors: Vec<String> = validator
            .iter_errors(&instance)
            .map(|e| format!("{} at {}", e, e.instance_path))
            .collect();
        assert!(errors.is_empty(), "{rel}: {errors:#?}");
    }
}

#[test]
fn schema_rejects_what_validate_rejects_structurally() {
    let schema = plan::schema_json(SchemaKind::Plan);
    let validator = jsonschema::draft7::new(&schema).unwrap_or_else(|e| panic!("{e}"));
    for rel in [
        "tests/data/unknown-field.yaml",
        "tests/data/wrong-unit.yaml",
        "tests/data/unknown-unit.yaml",
        "tests/data/wrong-type.yaml",
        "tests/data/version.yaml",
        "tests/data/enum-typo.yaml",
        "tests/data/missing-field.yaml",
        // A bound on a number: the schema's minimum.
        "tests/data/camera-rate-negative.yaml",
    ] {
        assert!(
            !validator.is_valid(&yaml_as_json(rel)),
            "{rel} passes the JSON Schema"
        );
    }
    // Quantities: a number (SI, within the field's bounds) or a string with a unit of the right
    // dimension (a length here: passages.approach_height, 5 to 300 mm).
    let length = &schema["properties"]["passages"]["properties"]["approach_height"];
    let v = jsonschema::draft7::new(length).unwrap_or_else(|e| panic!("{e}"));
    for ok in [
        serde_json::json!(0.2),
        serde_json::json!("200 mm"),
        serde_json::json!("+1.5e-2 m"),
        serde_json::json!("3cm"),
    ] {
        assert!(v.is_valid(&ok), "{ok}");
    }
    for bad in [
        // The bound is positive: the pattern refuses the sign (the value is checked by validate).
        serde_json::json!("-1.5e-2 m"),
        serde_json::json!("20 deg"),
        serde_json::json!("mm"),
        serde_json::json!("1 2 mm"),
        serde_json::json!("0.2"),
        serde_json::json!(true),
        serde_json::json!(0.4),
        serde_json::json!(0.001),
    ] {
        assert!(!v.is_valid(&bad), "{bad}");
    }
    assert!(length["description"]
        .as_str()
        .is_some_and(|d| d.contains("m, mm, cm")));
}

#[test]
fn the_schemas_carry_the_bounds_of_every_number() {
    // vision.camera_rate: 1 to 1000 Hz, so `camera_rate: -30` fails the schema.
    let schema = plan::schema_json(SchemaKind::Plan);
    let rate = &schema["properties"]["vision"]["properties"]["camera_rate"];
    let number = rate["anyOf"]
        .as_array()
        .and_then(|b| b.iter().find(|b| b["type"] == "number"))
        .cloned()
        .unwrap_or_default();
    assert_eq!(
        (number["minimum"].as_f64(), number["maximum"].as_f64()),
        (Some(1.0), Some(1000.0))
    );
    assert!(rate["description"]
        .as_str()
        .is_some_and(|d| d.contains("Allowed: 1 Hz to 1000 Hz")));
    let validator = jsonschema::draft7::new(&schema).unwrap_or_else(|e| panic!("{e}"));
    let mut paper = yaml_as_json("tasks/foam-block.yaml");
    assert!(validator.is_valid(&paper));
    paper["vision"]["camera_rate"] = serde_json::json!(-30);
    assert!(
        !validator.is_valid(&paper),
        "camera_rate: -30 passes the schema"
    );
    paper["vision"]["camera_rate"] = serde_json::json!(30);
    paper["passages"]["feed"] = serde_json::json!(1e-12);
    assert!(!validator.is_valid(&paper), "feed: 1e-12 passes the schema");
    // The cell's control period in SI: 1 to 100 ms. A string with a unit is only pattern-checked
    // by a JSON Schema validator; `softcut validate` range-checks it (tests/validate.rs).
    let cell_schema = plan::schema_json(SchemaKind::Cell);
    let v = jsonschema::draft7::new(&cell_schema).unwrap_or_else(|e| panic!("{e}"));
    let mut cell = yaml_as_json("calibrations/cell.yaml");
    assert!(v.is_valid(&cell));
    cell["control_period"] = serde_json::json!(1e-12);
    assert!(!v.is_valid(&cell));
    cell["control_period"] = serde_json::json!("1e-12 s");
    assert!(v.is_valid(&cell));
    // Every number-typed node of every published schema has a minimum and a maximum.
    fn walk(v: &Value, at: &str, missing: &mut Vec<String>) {
        match v {
            Value::Object(o) => {
                let numeric = matches!(
                    o.get("type").and_then(Value::as_str),
                    Some("number" | "integer")
                );
                if numeric
                    && o.get("enum").is_none()
                    && (o.get("minimum").is_none() || o.get("maximum").is_none())
                {
                    missing.push(at.to_string());
                }
                for (k, x) in o {
                    walk(x, &format!("{at}/{k}"), missing);
                }
            }
            Value::Array(a) => {
                for (i, x) in a.iter().enumerate() {
                    walk(x, &format!("{at}/{i}"), missing);
                }
            }
            _ => {}
        }
    }
    for kind in SchemaKind::ALL {
        let mut missing = Vec::new();
        walk(&plan::schema_json(kind), "", &mut missing);
        assert!(
            missing.is_empty(),
            "{}: numbers without bounds at {missing:#?}",
            kind.name()
        );
    }
}

/// Walk the `properties` of a schema (references resolved), calling `f(path, node)` for each.
fn each_property(root: &Value, node: &Value, path: &str, f: &mut dyn FnMut(&str, &Value)) {
    let node = match node.get("$ref").and_then(Value::as_str) {
        Some(r) => root
            .pointer(r.trim_start_matches('#'))
            .unwrap_or(&Value::Null),
        None => node,
    };
    if let Some(props) = node.get("properties").and_then(Value::as_object) {
        for (k, v) in props {
            let p = if path.is_empty() {
                k.clone()
            } else {
                format!("{path}.{k}")
            };
            f(&p, v);
            each_property(root, v, &p, f);
        }
    }
    for key in ["items", "allOf", "anyOf", "oneOf"] {
        match node.get(key) {
            Some(Value::Array(a)) => a.iter().for_each(|x| each_property(root, x, path, f)),
            Some(x @ Value::Object(_)) => each_property(root, x, &format!("{path}[]"), f),
            _ => {}
        }
    }
}

#[test]
fn every_field_is_described_and_each_schema_has_an_id() {
    for kind in SchemaKind::ALL {
        let schema = plan::schema_json(kind);
        assert_eq!(
            schema["$id"],
            format!("urn:softcut:schema:{}:1", kind.name()),
            "{}",
            kind.name()
        );
        let mut undescribed = Vec::new();
        let mut count = 0;
        each_property(&schema, &schema, "", &mut |p, v| {
            count += 1;
            let d = v.get("description").and_then(Value::as_str).unwrap_or("");
            if d.trim().len() < 8 {
                undescribed.push(p.to_string());
            }
        });
        assert!(count > 5, "{}: {count} fields", kind.name());
        assert!(
            undescribed.is_empty(),
            "{}: fields without a description: {undescribed:#?}",
            kind.name()
        );
        // A quantity's description names its units.
        each_property(&schema, &schema, "", &mut |p, v| {
            if v.get("x-unit").is_some() {
                let d = v["description"].as_str().unwrap_or("");
                assert!(d.contains("units: "), "{}: {p}: {d}", kind.name());
            }
        });
    }
}

#[test]
fn defaults_in_the_schema_are_valid_values_and_what_the_loader_assumes() {
    // Each default validates against its own field's schema.
    let mut seen = 0;
    for kind in SchemaKind::ALL {
        let schema = plan::schema_json(kind);
        each_property(&schema, &schema, "", &mut |p, v| {
            if let Some(d) = v.get("default") {
                seen += 1;
                let mut sub = v.clone();
                if let Some(o) = sub.as_object_mut() {
                    // Resolve the field's references against the root.
                    o.insert("definitions".into(), schema["definitions"].clone());
                }
                let val = jsonschema::draft7::new(&sub).unwrap_or_else(|e| panic!("{p}: {e}"));
                assert!(
                    val.is_valid(d),
                    "{}: {p}: default {d} is not valid",
                    kind.name()
                );
            }
        });
    }
    assert!(seen >= 5, "{seen} defaults");
    // The force sensor's range: omitted, the loader takes the schema's default (65 N, 5 N m).
    let schema = plan::schema_json(SchemaKind::ForceSensor);
    assert_eq!(
        schema["properties"]["range"]["default"],
        serde_json::json!({"force": 65, "torque": 5})
    );
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    for d in ["tasks", "calibrations"] {
        std::fs::create_dir_all(dir.path().join(d)).unwrap_or_else(|e| panic!("{e}"));
        for e in std::fs::read_dir(root().join(d)).unwrap_or_else(|e| panic!("{e}")) {
            let e = e.unwrap_or_else(|e| panic!("{e}"));
            let text = std::fs::read_to_string(e.path()).unwrap_or_default();
            let text: Vec<&str> = text.lines().filter(|l| !l.starts_with("range:")).collect();
            std::fs::write(
                dir.path().join(d).join(e.file_name()),
                text.join("\n") + "\n",
            )
            .unwrap_or_else(|e| panic!("{e}"));
        }
    }
    let cal = std::fs::read_to_string(dir.path().join("calibrations/force-sensor.yaml"))
        .unwrap_or_default();
    assert!(!cal.contains("range:") || cal.contains("# Measuring range"));
    let plan =
        plan::load(&dir.path().join("tasks/foam-block.yaml")).unwrap_or_else(|d| panic!("{d:?}"));
    let r = &plan.calibration.force_sensor;
    assert_eq!((r.range_force_n, r.range_torque_nm), (65.0, 5.0));
}

#[test]
fn a_negative_rate_written_with_its_unit_fails_the_schema() {
    let schema = plan::schema_json(SchemaKind::Plan);
    let validator = jsonschema::draft7::new(&schema).unwrap_or_else(|e| panic!("{e}"));
    let mut paper = yaml_as_json("tasks/foam-block.yaml");
    paper["vision"]["camera_rate"] = serde_json::json!("-30 Hz");
    assert!(
        !validator.is_valid(&paper),
        "camera_rate: \"-30 Hz\" passes"
    );
    paper["vision"]["camera_rate"] = serde_json::json!("30 Hz");
    assert!(validator.is_valid(&paper));
    // A field whose bound allows negative values keeps the sign (the workspace box in O).
    paper["limits"]["workspace"]["min"] = serde_json::json!(["-50 mm", "-50 mm", "-10 mm"]);
    assert!(validator.is_valid(&paper));
}
