//! Structural check of a located YAML tree against the generated JSON Schema, reporting every
//! problem (not just the first) with its position, and turning the tree into JSON for serde.
//!
//! Supports the subset schemars emits for the file types: `$ref`, `type`, `properties`,
//! `required`, `additionalProperties: false`, `items`, `minItems`/`maxItems`, `enum`, `const`,
//! `minimum`, `anyOf`, and the softcut keyword `x-unit` (quantities, checked with `units`).

use serde_json::{Map, Number, Value as Json};

use super::yaml::{Node, Value};
use crate::units::{self, Dimension};

/// A located structural problem.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    pub path: String,
    pub line: usize,
    pub column: usize,
    pub message: String,
    pub help: Option<String>,
}

pub struct Checker<'a> {
    root: &'a Json,
    /// The first [`super::MAX_DIAGNOSTICS_PER_FILE`] problems...
    pub problems: Vec<Problem>,
    /// ... how many more there were, and where the first of them is.
    pub left_out: usize,
    pub left_out_at: Option<(usize, usize)>,
}

fn join(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_string()
    } else {
        format!("{path}.{key}")
    }
}

/// Closest allowed name to `name`, if reasonably close (Levenshtein distance, `strsim`).
pub fn closest<'b>(name: &str, allowed: &[&'b str]) -> Option<&'b str> {
    allowed
        .iter()
        .map(|a| (strsim::levenshtein(&name.to_lowercase(), a), *a))
        .filter(|(d, a)| *d <= (a.len() / 2).max(2) || a.contains(name) || name.contains(a))
        .min_by_key(|(d, _)| *d)
        .map(|(_, a)| a)
}

fn dimension_named(name: &str) -> Option<Dimension> {
    Dimension::ALL.into_iter().find(|d| d.name() == name)
}

fn type_name(n: &Node) -> &'static str {
    match &n.value {
        Value::Scalar { quoted: true, .. } => "a string",
        Value::Scalar { text, .. } => match plain_scalar(text) {
            Json::Null => "null",
            Json::Bool(_) => "a boolean",
            Json::Number(_) => "a number",
            _ => "a string",
        },
        Value::Seq(_) => "a list",
        Value::Map(_) => "a mapping",
    }
}

/// True for the YAML spellings of NaN and infinities.
pub fn is_non_finite_literal(text: &str) -> bool {
    let t = text
        .trim()
        .trim_start_matches(['+', '-'])
        .to_ascii_lowercase();
    matches!(t.as_str(), ".nan" | "nan" | ".inf" | "inf" | "infinity")
}

/// YAML 1.2 core schema reading of a plain scalar (NaN and infinities stay strings here and are
/// refused where a number is expected).
fn plain_scalar(text: &str) -> Json {
    let t = text.trim();
    match t {
        "" | "~" | "null" | "Null" | "NULL" => return Json::Null,
        "true" | "True" | "TRUE" => return Json::Bool(true),
        "false" | "False" | "FALSE" => return Json::Bool(false),
        _ => {}
    }
    if let Ok(i) = t.parse::<i64>() {
        return Json::Number(Number::from(i));
    }
    if t.starts_with(|c: char| c.is_ascii_digit() || c == '-' || c == '+' || c == '.')
        && !is_non_finite_literal(t)
    {
        if let Ok(x) = t.parse::<f64>() {
            if let Some(n) = Number::from_f64(x) {
                return Json::Number(n);
            }
        }
    }
    Json::String(t.to_string())
}

/// The JSON reading of a located YAML tree (YAML 1.2 core schema for plain scalars).
pub fn to_json(n: &Node) -> Json {
    match &n.value {
        Value::Scalar { text, quoted: true } => Json::String(text.clone()),
        Value::Scalar { text, .. } => plain_scalar(text),
        Value::Seq(items) => Json::Array(items.iter().map(to_json).collect()),
        Value::Map(entries) => {
            let mut m = Map::new();
            for (k, v) in entries {
                m.insert(k.name.clone(), to_json(v));
            }
            Json::Object(m)
        }
    }
}

impl<'a> Checker<'a> {
    pub fn new(root: &'a Json) -> Self {
        Checker {
            root,
            problems: Vec::new(),
            left_out: 0,
            left_out_at: None,
        }
    }

    fn report(
        &mut self,
        path: &str,
        line: usize,
        column: usize,
        message: String,
        help: Option<String>,
    ) {
        if self.is_full() {
            self.left_out += 1;
            self.left_out_at.get_or_insert((line, column));
            return;
        }
        self.problems.push(Problem {
            path: path.to_string(),
            line,
            column,
            message,
            help,
        });
    }

    /// True once no more problems are kept (further ones are only counted).
    fn is_full(&self) -> bool {
        self.problems.len() >= super::MAX_DIAGNOSTICS_PER_FILE
    }

    fn report_not_allowed(
        &mut self,
        path: &str,
        line: usize,
        col: usize,
        value: &Json,
        allowed: &[&Json],
    ) {
        let names: Vec<String> = allowed.iter().map(|a| a.to_string()).collect();
        let hint = match value {
            Json::String(s) => {
                let strs: Vec<&str> = allowed.iter().filter_map(|a| a.as_str()).collect();
                closest(s, &strs).map(|c| format!("did you mean `{c}`? "))
            }
            _ => None,
        }
        .unwrap_or_default();
        self.report(
            path,
            line,
            col,
            format!("{value} is not allowed here"),
            Some(format!("{hint}allowed: {}", names.join(", "))),
        );
    }

    fn resolve(&self, schema: &'a Json) -> &'a Json {
        let mut s = schema;
        for _ in 0..16 {
            match s.get("$ref").and_then(Json::as_str) {
                Some(r) => {
                    let ptr = r.trim_start_matches('#');
                    match self.root.pointer(ptr) {
                        Some(t) => s = t,
                        None => return s,
                    }
                }
                None => return s,
            }
        }
        s
    }

    /// Check `node` against `schema` at `path` and return its JSON value (problems recorded).
    pub fn check(&mut self, node: &Node, schema: &'a Json, path: &str) -> Json {
        let schema = self.resolve(schema);
        let value = to_json(node);
        let before = self.problems.len();
        self.check_inner(node, schema, path, &value);
        if self.problems.len() > before {
            Json::Null
        } else {
            value
        }
    }

    fn check_inner(&mut self, node: &Node, schema: &'a Json, path: &str, value: &Json) {
        let schema = self.resolve(schema);
        let (line, col) = (node.line, node.column);
        // NaN / infinity anywhere a value is written unquoted.
        if let Value::Scalar {
            text,
            quoted: false,
        } = &node.value
        {
            if is_non_finite_literal(text) {
                self.report(
                    path,
                    line,
                    col,
                    format!("`{text}` is not a finite number"),
                    Some("NaN and infinities are not allowed; write a finite value".into()),
                );
                return;
            }
        }
        if let Some(unit) = schema.get("x-unit").and_then(Json::as_str) {
            let dim = dimension_named(unit);
            let result = match (value, dim) {
                (Json::Number(n), Some(_)) => {
                    n.as_f64().filter(|x| x.is_finite()).map(|_| ()).ok_or(None)
                }
                (Json::String(s), Some(d)) => units::parse(s, d).map(|_| ()).map_err(Some),
                _ => Err(None),
            };
            if let Err(e) = result {
                let d = dim.unwrap_or(Dimension::Length);
                let message = match e {
                    Some(e) => format!("{e}"),
                    None => format!("expected a {}, found {}", d.name(), type_name(node)),
                };
                self.report(path, line, col, message, Some(units::help_for(d)));
            }
            return;
        }
        if let Some(branches) = schema.get("allOf").and_then(Json::as_array) {
            for b in branches {
                self.check_inner(node, b, path, value);
            }
        }
        if let Some(branches) = schema
            .get("anyOf")
            .or_else(|| schema.get("oneOf"))
            .and_then(Json::as_array)
        {
            let consts: Vec<&Json> = branches
                .iter()
                .filter_map(|b| self.resolve(b).get("const"))
                .collect();
            if !consts.is_empty() && consts.len() == branches.len() {
                if !consts.contains(&value) {
                    self.report_not_allowed(path, line, col, value, &consts);
                }
                return;
            }
            let mut first_errors = None;
            for b in branches {
                let mut sub = Checker::new(self.root);
                sub.check_inner(node, b, path, value);
                if sub.problems.is_empty() {
                    return;
                }
                let is_null_branch =
                    self.resolve(b).get("type").and_then(Json::as_str) == Some("null");
                if first_errors.is_none() && !is_null_branch {
                    first_errors = Some(sub.problems);
                }
            }
            self.problems.extend(first_errors.unwrap_or_default());
            return;
        }
        if let Some(c) = schema.get("const") {
            if c != value {
                self.report(path, line, col, format!("must be {c}"), None);
            }
            return;
        }
        if let Some(allowed) = schema.get("enum").and_then(Json::as_array) {
            if !allowed.contains(value) {
                let allowed: Vec<&Json> = allowed.iter().collect();
                self.report_not_allowed(path, line, col, value, &allowed);
                return;
            }
        }
        let types: Vec<&str> = match schema.get("type") {
            Some(Json::String(t)) => vec![t.as_str()],
            Some(Json::Array(ts)) => ts.iter().filter_map(Json::as_str).collect(),
            _ => vec![],
        };
        if !types.is_empty() {
            let ok = types.iter().any(|t| match *t {
                "object" => value.is_object(),
                "array" => value.is_array(),
                "string" => value.is_string(),
                "number" => value.is_number(),
                "integer" => value.is_i64() || value.is_u64(),
                "boolean" => value.is_boolean(),
                "null" => value.is_null(),
                _ => true,
            });
            if !ok {
                let expected: Vec<String> = types
                    .iter()
                    .map(|t| match *t {
                        "object" => "a mapping".to_string(),
                        "array" => "a list".to_string(),
                        "integer" => "a whole number".to_string(),
                        other => format!("a {other}"),
                    })
                    .collect();
                let help = schema
                    .get("description")
                    .and_then(Json::as_str)
                    .map(str::to_string);
                self.report(
                    path,
                    line,
                    col,
                    format!(
                        "expected {}, found {}",
                        expected.join(" or "),
                        type_name(node)
                    ),
                    help,
                );
                return;
            }
        }
        let int_max = match schema.get("format").and_then(Json::as_str) {
            Some("uint8") => Some(f64::from(u8::MAX)),
            Some("uint16") => Some(f64::from(u16::MAX)),
            Some("uint32") => Some(f64::from(u32::MAX)),
            Some("int32") => Some(f64::from(i32::MAX)),
            _ => None,
        };
        if let (Some(max), Some(x)) = (int_max, value.as_f64()) {
            if x > max {
                self.report(
                    path,
                    line,
                    col,
                    format!("{x} is too large (at most {max})"),
                    None,
                );
            }
        }
        if let (Some(min), Some(x)) = (schema.get("minimum").and_then(Json::as_f64), value.as_f64())
        {
            if x < min {
                self.report(
                    path,
                    line,
                    col,
                    format!("must be at least {min}, found {x}"),
                    None,
                );
            }
        }
        if let (Some(max), Some(x)) = (schema.get("maximum").and_then(Json::as_f64), value.as_f64())
        {
            if x > max {
                self.report(
                    path,
                    line,
                    col,
                    format!("must be at most {max}, found {x}"),
                    None,
                );
            }
        }
        match &node.value {
            Value::Map(entries) => self.check_map(node, entries, schema, path),
            Value::Seq(items) => {
                let n = items.len() as u64;
                let min = schema.get("minItems").and_then(Json::as_u64);
                let max = schema.get("maxItems").and_then(Json::as_u64);
                if min.is_some_and(|m| n < m) || max.is_some_and(|m| n > m) {
                    let want = match (min, max) {
                        (Some(a), Some(b)) if a == b => format!("exactly {a}"),
                        (Some(a), Some(b)) => format!("{a} to {b}"),
                        (Some(a), None) => format!("at least {a}"),
                        (None, Some(b)) => format!("at most {b}"),
                        _ => String::new(),
                    };
                    self.report(
                        path,
                        line,
                        col,
                        format!("expected {want} items, found {n}"),
                        None,
                    );
                }
                if let Some(item_schema) = schema.get("items") {
                    for (i, item) in items.iter().enumerate() {
                        let p = format!("{path}[{i}]");
                        let v = to_json(item);
                        self.check_inner(item, item_schema, &p, &v);
                    }
                }
            }
            Value::Scalar { .. } => {}
        }
    }

    fn check_map(
        &mut self,
        node: &Node,
        entries: &[(super::yaml::Key, Node)],
        schema: &'a Json,
        path: &str,
    ) {
        let props = schema.get("properties").and_then(Json::as_object);
        let allowed: Vec<&str> = props
            .map(|p| p.keys().map(String::as_str).collect())
            .unwrap_or_default();
        let closed = schema.get("additionalProperties") == Some(&Json::Bool(false));
        for (key, child) in entries {
            let p = join(path, &key.name);
            match props.and_then(|ps| ps.get(&key.name)) {
                Some(s) => {
                    let v = to_json(child);
                    self.check_inner(child, s, &p, &v);
                }
                None if closed && self.is_full() => {
                    // Counted only: no suggestion worked out for it.
                    self.report(&p, key.line, key.column, String::new(), None);
                }
                None if closed => {
                    let help = match closest(&key.name, &allowed) {
                        Some(c) => {
                            format!("did you mean `{c}`? allowed here: {}", allowed.join(", "))
                        }
                        None => format!("allowed here: {}", allowed.join(", ")),
                    };
                    self.report(
                        &p,
                        key.line,
                        key.column,
                        format!("unknown field `{}`", key.name),
                        Some(help),
                    );
                }
                None => {}
            }
        }
        if let Some(required) = schema.get("required").and_then(Json::as_array) {
            for r in required.iter().filter_map(Json::as_str) {
                if !entries.iter().any(|(k, _)| k.name == r) {
                    let desc = props
                        .and_then(|ps| ps.get(r))
                        .map(|s| self.resolve(s))
                        .and_then(|s| s.get("description"))
                        .and_then(Json::as_str)
                        .map(|d| format!("add `{r}:` ({d})"))
                        .unwrap_or_else(|| format!("add `{r}:`"));
                    let where_ = if path.is_empty() {
                        "the file".to_string()
                    } else {
                        format!("`{path}`")
                    };
                    self.report(
                        &join(path, r),
                        node.line,
                        node.column,
                        format!("missing field `{r}` in {where_}"),
                        Some(desc),
                    );
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn suggestions_are_the_close_names_only() {
        let allowed = ["cutting_angle", "curve", "calibration", "force"];
        assert_eq!(closest("cuting_angle", &allowed), Some("cutting_angle"));
        assert_eq!(closest("Force", &allowed), Some("force"));
        assert_eq!(closest("zzzzzzzz", &allowed), None);
        // Two edits from "force" (of 5 letters: at most 2 allowed), three are too many.
        assert_eq!(closest("farce", &allowed), Some("force"));
        assert_eq!(closest("fxrxx", &allowed), None);
    }

    #[test]
    fn plain_scalars_follow_the_yaml_core_schema() {
        assert_eq!(plain_scalar("12"), Json::from(12));
        assert_eq!(plain_scalar("-1.5e-3"), Json::from(-1.5e-3));
        assert_eq!(plain_scalar("~"), Json::Null);
        assert_eq!(plain_scalar("true"), Json::Bool(true));
        assert_eq!(plain_scalar("200 mm"), Json::from("200 mm"));
        // NaN and infinities never become numbers.
        for t in [".nan", ".inf", "-.inf", "inf", "NaN", "1e400"] {
            assert!(!plain_scalar(t).is_number(), "{t}");
        }
        assert!(is_non_finite_literal("-.Inf") && !is_non_finite_literal("info"));
    }
}
