//! Cut-plan and calibration files: the only code that knows YAML.
//!
//! Pipeline per file: guarded read -> located YAML tree ([`yaml`]) -> structural check against the
//! generated JSON Schema, every problem located ([`check`]) -> serde into the file types ([`raw`])
//! -> semantic checks (paths located back in the tree) -> the typed SI [`model`].
#![allow(non_snake_case)]

pub mod check;
pub mod model;
pub mod raw;
mod semantic;
pub mod yaml;

use std::fmt;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde_json::json;

pub use model::Plan;

/// Severity of a diagnostic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Severity {
    Error,
    Warning,
}

impl Severity {
    pub fn as_str(self) -> &'static str {
        match self {
            Severity::Error => "error",
            Severity::Warning => "warning",
        }
    }
}

/// One problem in one file, located (1-based line and column) with the field path
/// (`passages.depths[2]`) and a hint.
#[derive(Debug, Clone, PartialEq)]
pub struct Diagnostic {
    pub severity: Severity,
    pub file: PathBuf,
    pub line: usize,
    pub column: usize,
    pub path: String,
    pub message: String,
    pub help: Option<String>,
}

impl Diagnostic {
    pub fn to_json(&self) -> serde_json::Value {
        json!({
            "severity": self.severity.as_str(),
            "file": self.file.display().to_string(),
            "line": self.line,
            "column": self.column,
            "path": self.path,
            "message": self.message,
            "help": self.help,
        })
    }
}

impl fmt::Display for Diagnostic {
    /// `file:line:column: error: message`, then `  = field: path` and `  = help: ...`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}:{}:{}: {}: {}",
            self.file.display(),
            self.line,
            self.column,
            self.severity.as_str(),
            self.message
        )?;
        if !self.path.is_empty() {
            write!(f, "\n  = field: {}", self.path)?;
        }
        if let Some(h) = &self.help {
            write!(f, "\n  = help: {h}")?;
        }
        Ok(())
    }
}

/// Result of validating several plan files.
#[derive(Debug, Clone, Default)]
pub struct ValidationReport {
    pub diagnostics: Vec<Diagnostic>,
    /// Files that could not be read at all (exit code 2 in the CLI).
    pub unreadable: Vec<PathBuf>,
}

impl ValidationReport {
    pub fn valid(&self) -> bool {
        self.error_count() == 0
    }
    pub fn error_count(&self) -> usize {
        self.diagnostics
            .iter()
            .filter(|d| d.severity == Severity::Error)
            .count()
    }
    pub fn warning_count(&self) -> usize {
        self.diagnostics
            .iter()
            .filter(|d| d.severity == Severity::Warning)
            .count()
    }
    /// The contract's JSON: `{valid, error_count, warning_count, diagnostics: [...]}`.
    pub fn to_json(&self) -> serde_json::Value {
        json!({
            "valid": self.valid(),
            "error_count": self.error_count(),
            "warning_count": self.warning_count(),
            "diagnostics": self.diagnostics.iter().map(Diagnostic::to_json).collect::<Vec<_>>(),
        })
    }
    /// Text rendering, one block per diagnostic, and a summary line.
    pub fn render_text(&self) -> String {
        let mut out = String::new();
        for d in &self.diagnostics {
            out.push_str(&d.to_string());
            out.push('\n');
        }
        out
    }
}

/// The kinds of files softcut reads, each with its own schema.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SchemaKind {
    #[default]
    Plan,
    Robot,
    Cell,
    Camera,
    ForceSensor,
}

impl SchemaKind {
    pub const ALL: [SchemaKind; 5] = [
        SchemaKind::Plan,
        SchemaKind::Robot,
        SchemaKind::Cell,
        SchemaKind::Camera,
        SchemaKind::ForceSensor,
    ];
    /// Name on the command line and in `schema/<name>.schema.json`.
    pub fn name(self) -> &'static str {
        match self {
            SchemaKind::Plan => "plan",
            SchemaKind::Robot => "robot",
            SchemaKind::Cell => "cell",
            SchemaKind::Camera => "camera",
            SchemaKind::ForceSensor => "force-sensor",
        }
    }
    pub fn from_name(name: &str) -> Option<SchemaKind> {
        SchemaKind::ALL.into_iter().find(|k| k.name() == name)
    }
}

/// Draft-07 JSON Schema of one file kind (schemars, `SchemaSettings::draft07()`).
pub fn schema_json(kind: SchemaKind) -> serde_json::Value {
    let generator = schemars::generate::SchemaSettings::draft07().into_generator();
    let schema = match kind {
        SchemaKind::Plan => generator.into_root_schema_for::<raw::PlanFile>(),
        SchemaKind::Robot => generator.into_root_schema_for::<raw::RobotFile>(),
        SchemaKind::Cell => generator.into_root_schema_for::<raw::CellFile>(),
        SchemaKind::Camera => generator.into_root_schema_for::<raw::CameraFile>(),
        SchemaKind::ForceSensor => generator.into_root_schema_for::<raw::ForceSensorFile>(),
    };
    schema.to_value()
}

/// SHA-256 of a file, lowercase hex.
pub fn sha256_file(path: &Path) -> Result<String, std::io::Error> {
    use sha2::{Digest, Sha256};
    let bytes = std::fs::read(path)?;
    let digest = Sha256::digest(&bytes);
    Ok(digest.iter().map(|b| format!("{b:02x}")).collect())
}

/// Accumulates the diagnostics of one file.
pub(crate) struct Sink<'a> {
    pub file: PathBuf,
    pub tree: Option<&'a yaml::Node>,
    pub out: Vec<Diagnostic>,
}

impl Sink<'_> {
    pub fn push(&mut self, severity: Severity, path: &str, message: String, help: Option<String>) {
        let (line, column) = self.tree.map(|t| t.locate(path)).unwrap_or((1, 1));
        self.out.push(Diagnostic {
            severity,
            file: self.file.clone(),
            line,
            column,
            path: path.to_string(),
            message,
            help,
        });
    }
    pub fn error(&mut self, path: &str, message: impl Into<String>, help: impl Into<String>) {
        self.push(Severity::Error, path, message.into(), Some(help.into()));
    }
    pub fn warning(&mut self, path: &str, message: impl Into<String>, help: impl Into<String>) {
        self.push(Severity::Warning, path, message.into(), Some(help.into()));
    }
}

/// Why a file failed to load.
#[derive(Debug)]
pub(crate) enum FileError {
    /// Could not be read at all (missing, permission...).
    Unreadable(Diagnostic),
    /// Read but invalid.
    Invalid(Vec<Diagnostic>),
}

fn diag(
    file: &Path,
    line: usize,
    column: usize,
    path: &str,
    message: String,
    help: Option<String>,
) -> Diagnostic {
    Diagnostic {
        severity: Severity::Error,
        file: file.to_path_buf(),
        line,
        column,
        path: path.to_string(),
        message,
        help,
    }
}

/// Read, check and deserialize one file of `kind`; returns the raw value and its located tree.
pub(crate) fn read_file<T: DeserializeOwned>(
    path: &Path,
    kind: SchemaKind,
) -> Result<(T, yaml::Node), FileError> {
    let meta = std::fs::metadata(path).map_err(|e| {
        FileError::Unreadable(diag(path, 1, 1, "", format!("cannot read file: {e}"), None))
    })?;
    if meta.len() > yaml::MAX_BYTES as u64 {
        return Err(FileError::Invalid(vec![diag(
            path,
            1,
            1,
            "",
            format!(
                "file is {} bytes, larger than the {} byte limit",
                meta.len(),
                yaml::MAX_BYTES
            ),
            Some("plan and calibration files are small text files".into()),
        )]));
    }
    let bytes = std::fs::read(path).map_err(|e| {
        FileError::Unreadable(diag(path, 1, 1, "", format!("cannot read file: {e}"), None))
    })?;
    let tree = yaml::parse(&bytes).map_err(|e| {
        FileError::Invalid(vec![diag(path, e.line, e.column, "", e.message, e.help)])
    })?;
    let schema = schema_json(kind);
    let mut checker = check::Checker::new(&schema);
    let value = checker.check(&tree, &schema, "");
    if !checker.problems.is_empty() {
        return Err(FileError::Invalid(
            checker
                .problems
                .into_iter()
                .map(|p| diag(path, p.line, p.column, &p.path, p.message, p.help))
                .collect(),
        ));
    }
    match serde_json::from_value::<T>(value) {
        Ok(v) => Ok((v, tree)),
        Err(e) => Err(FileError::Invalid(vec![diag(
            path,
            tree.line,
            tree.column,
            "",
            format!("{e}"),
            None,
        )])),
    }
}

/// Load a plan and every calibration it references, fully validated, in SI units.
/// Warnings do not fail the load; any error does, with every diagnostic found.
pub fn load(path: &Path) -> Result<Plan, Vec<Diagnostic>> {
    let o = semantic::load_plan(path);
    match o.plan {
        Some(p) => Ok(p),
        None => Err(o.diagnostics),
    }
}

/// Validate plan files (and their calibrations); every problem of every file in one report.
pub fn validate_paths(paths: &[PathBuf]) -> ValidationReport {
    let mut report = ValidationReport::default();
    for p in paths {
        let o = semantic::load_plan(p);
        if o.unreadable {
            report.unreadable.push(p.clone());
        }
        report.diagnostics.extend(o.diagnostics);
    }
    report
}
