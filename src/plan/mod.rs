//! Cut-plan and calibration files: the only code that knows YAML.
//!
//! Pipeline per file: one guarded read (a regular file of at most [`MAX_FILE_BYTES`], opened
//! without blocking) -> located YAML tree ([`yaml`]) -> is it a file of the expected kind at all
//! (else nothing of it is quoted) -> structural check against the generated JSON Schema, every
//! problem located ([`check`]) -> serde into the file types ([`raw`]) -> the physical bound of
//! every value ([`bounds`], one table) and the cross-field rules ([`rules`]), located back in
//! the tree -> the typed SI [`model`].
#![allow(non_snake_case)]

pub mod bounds;
pub mod check;
pub mod connection;
pub mod model;
pub mod raw;
pub mod rules;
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
    /// Text rendering, one block per diagnostic (the CLI prints the summary on stderr).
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
    Connection,
}

impl SchemaKind {
    pub const ALL: [SchemaKind; 6] = [
        SchemaKind::Plan,
        SchemaKind::Robot,
        SchemaKind::Cell,
        SchemaKind::Camera,
        SchemaKind::ForceSensor,
        SchemaKind::Connection,
    ];
    /// Name on the command line and in `schema/<name>.schema.json`.
    pub fn name(self) -> &'static str {
        match self {
            SchemaKind::Plan => "plan",
            SchemaKind::Robot => "robot",
            SchemaKind::Cell => "cell",
            SchemaKind::Camera => "camera",
            SchemaKind::ForceSensor => "force-sensor",
            SchemaKind::Connection => "connection",
        }
    }
    pub fn from_name(name: &str) -> Option<SchemaKind> {
        SchemaKind::ALL.into_iter().find(|k| k.name() == name)
    }
    /// What a file of this kind is, in messages.
    pub fn title(self) -> &'static str {
        match self {
            SchemaKind::Plan => "cut plan",
            SchemaKind::Robot => "robot model",
            SchemaKind::Cell => "cell calibration",
            SchemaKind::Camera => "camera calibration",
            SchemaKind::ForceSensor => "force sensor calibration",
            SchemaKind::Connection => "cell connection",
        }
    }
}

/// The schema as schemars generates it from [`raw`], without the bounds: what the structural
/// check uses (the bounds are checked, with their units and reasons, by [`bounds::check`]).
pub(crate) fn structural_schema(kind: SchemaKind) -> serde_json::Value {
    let generator = schemars::generate::SchemaSettings::draft07().into_generator();
    let schema = match kind {
        SchemaKind::Plan => generator.into_root_schema_for::<raw::PlanFile>(),
        SchemaKind::Robot => generator.into_root_schema_for::<raw::RobotFile>(),
        SchemaKind::Cell => generator.into_root_schema_for::<raw::CellFile>(),
        SchemaKind::Camera => generator.into_root_schema_for::<raw::CameraFile>(),
        SchemaKind::ForceSensor => generator.into_root_schema_for::<raw::ForceSensorFile>(),
        SchemaKind::Connection => generator.into_root_schema_for::<connection::ConnectionFile>(),
    };
    schema.to_value()
}

/// Draft-07 JSON Schema of one file kind (schemars, `SchemaSettings::draft07()`), with the
/// physical bounds of [`bounds::table`] as `minimum`/`maximum` (SI, on the number branch of each
/// quantity) and in each bounded field's description.
pub fn schema_json(kind: SchemaKind) -> serde_json::Value {
    let mut schema = structural_schema(kind);
    bounds::annotate_schema(kind, &mut schema);
    schema
}

/// SHA-256 of bytes, lowercase hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::{Digest, Sha256};
    let digest = Sha256::digest(bytes);
    digest.iter().map(|b| format!("{b:02x}")).collect()
}

/// SHA-256 of a file, lowercase hex, read with the loader's guards (a regular file of at most
/// [`MAX_FILE_BYTES`]). Prefer the hash of what a load read: [`SourceFile::sha256`].
pub fn sha256_file(path: &Path) -> Result<String, std::io::Error> {
    let bytes = read_guarded(path).map_err(std::io::Error::other)?;
    Ok(sha256_hex(&bytes))
}

/// Largest plan or calibration file read (1 MiB).
pub const MAX_FILE_BYTES: usize = yaml::MAX_BYTES;

/// One file a load read, exactly as read (each file is read once).
#[derive(Debug, Clone, PartialEq)]
pub struct SourceFile {
    pub path: PathBuf,
    pub bytes: Vec<u8>,
    pub sha256: String,
}

/// A loaded plan and the files it was built from: the plan first, then each calibration file
/// once, as read (so a recording can hash and attach exactly them, without reading again).
#[derive(Debug, Clone)]
pub struct Loaded {
    pub plan: Plan,
    pub files: Vec<SourceFile>,
}

impl Loaded {
    /// The plan file as read.
    pub fn plan_file(&self) -> Option<&SourceFile> {
        self.files.first()
    }
}

/// Why a load failed: every diagnostic, and whether the plan file itself could not be read
/// (exit 2) rather than being invalid (exit 1).
#[derive(Debug, Clone)]
pub struct LoadFailure {
    pub diagnostics: Vec<Diagnostic>,
    pub unreadable: bool,
}

/// Most diagnostics reported for one file; past it, one more says how many were left out.
pub const MAX_DIAGNOSTICS_PER_FILE: usize = 100;

/// Accumulates the diagnostics of one file (at most [`MAX_DIAGNOSTICS_PER_FILE`] of its own;
/// the rest are counted, and summed up by [`Sink::finish`]).
pub(crate) struct Sink<'a> {
    pub file: PathBuf,
    pub tree: Option<&'a yaml::Node>,
    pub out: Vec<Diagnostic>,
    own: usize,
    dropped: Dropped,
}

/// Diagnostics of one file left out past the limit.
#[derive(Default, Clone, Copy)]
struct Dropped {
    count: usize,
    errors: bool,
    at: (usize, usize),
}

impl Dropped {
    fn add(&mut self, n: usize, severity: Severity, at: (usize, usize)) {
        if self.count == 0 {
            self.at = at;
        }
        self.count += n;
        self.errors |= severity == Severity::Error;
    }
    fn summary(&self, file: &Path) -> Option<Diagnostic> {
        (self.count > 0).then(|| Diagnostic {
            severity: if self.errors {
                Severity::Error
            } else {
                Severity::Warning
            },
            file: file.to_path_buf(),
            line: self.at.0,
            column: self.at.1,
            path: String::new(),
            message: format!(
                "{LEFT_OUT_PREFIX}{} more problem(s) in this file, not reported (at most {MAX_DIAGNOSTICS_PER_FILE} a file are)",
                self.count
            ),
            help: Some("fix the ones above and validate again".into()),
        })
    }
}

/// How a summary of diagnostics left out begins (followed by their number).
const LEFT_OUT_PREFIX: &str = "and ";

/// The number of diagnostics a summary says were left out, if `d` is one.
fn left_out(d: &Diagnostic) -> Option<usize> {
    if !d.path.is_empty() {
        return None;
    }
    let rest = d.message.strip_prefix(LEFT_OUT_PREFIX)?;
    let (n, tail) = rest.split_once(' ')?;
    tail.starts_with("more problem(s) in this file, not reported")
        .then(|| n.parse().ok())
        .flatten()
}

/// At most [`MAX_DIAGNOSTICS_PER_FILE`] diagnostics of each file, in order, then for each file
/// over it one saying how many more there were (counting those an earlier limit left out).
pub(crate) fn limit_per_file(ds: Vec<Diagnostic>) -> Vec<Diagnostic> {
    let mut files: Vec<(PathBuf, usize, Dropped)> = Vec::new();
    let mut out = Vec::new();
    for d in ds {
        let i = match files.iter().position(|(f, _, _)| *f == d.file) {
            Some(i) => i,
            None => {
                files.push((d.file.clone(), 0, Dropped::default()));
                files.len() - 1
            }
        };
        let (_, kept, dropped) = &mut files[i];
        if let Some(n) = left_out(&d) {
            dropped.add(n, d.severity, (d.line, d.column));
        } else if *kept < MAX_DIAGNOSTICS_PER_FILE {
            *kept += 1;
            out.push(d);
        } else {
            dropped.add(1, d.severity, (d.line, d.column));
        }
    }
    out.extend(files.iter().filter_map(|(f, _, d)| d.summary(f)));
    out
}

impl<'a> Sink<'a> {
    pub fn new(file: &Path, tree: Option<&'a yaml::Node>) -> Sink<'a> {
        Sink {
            file: file.to_path_buf(),
            tree,
            out: Vec::new(),
            own: 0,
            dropped: Dropped::default(),
        }
    }
    /// True when an error was found (kept or left out past the limit).
    pub fn has_errors(&self) -> bool {
        self.dropped.errors || self.out.iter().any(|d| d.severity == Severity::Error)
    }
    /// The diagnostics, with a summary of those left out past the limit.
    pub fn finish(mut self) -> Vec<Diagnostic> {
        if let Some(d) = self.dropped.summary(&self.file) {
            self.out.push(d);
        }
        self.out
    }
}

impl Sink<'_> {
    pub fn push(&mut self, severity: Severity, path: &str, message: String, help: Option<String>) {
        if self.own >= MAX_DIAGNOSTICS_PER_FILE {
            // Past the limit: counted, not located (locating is a walk of the tree).
            let at = self.dropped.at;
            let at = if self.dropped.count == 0 {
                self.tree.map(|t| t.locate(path)).unwrap_or((1, 1))
            } else {
                at
            };
            self.dropped.add(1, severity, at);
            return;
        }
        self.own += 1;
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
    /// True when an error of this file is already at `path` or inside it (`path[1]`,
    /// `path.x`): a rule about a value its bound already refused says nothing more.
    pub fn has_error_under(&self, path: &str) -> bool {
        self.out.iter().any(|d| {
            d.severity == Severity::Error
                && d.file == self.file
                && d.path.strip_prefix(path).is_some_and(|rest| {
                    rest.is_empty() || rest.starts_with('[') || rest.starts_with('.')
                })
        })
    }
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

#[cfg(target_os = "linux")]
const O_NONBLOCK: i32 = 0o4000;
#[cfg(any(target_os = "macos", target_os = "ios", target_os = "freebsd"))]
const O_NONBLOCK: i32 = 0x0004;

fn file_type_name(t: std::fs::FileType) -> &'static str {
    #[cfg(unix)]
    {
        use std::os::unix::fs::FileTypeExt;
        if t.is_fifo() {
            return "a FIFO";
        }
        if t.is_char_device() {
            return "a character device";
        }
        if t.is_block_device() {
            return "a block device";
        }
        if t.is_socket() {
            return "a socket";
        }
    }
    if t.is_dir() {
        "a directory"
    } else {
        "not a regular file"
    }
}

fn too_large(path: &Path, len: u64) -> String {
    format!(
        "`{}` is {len} bytes, larger than the {MAX_FILE_BYTES} byte limit (plan and calibration files are small text files)",
        path.display()
    )
}

/// The one read of a plan or calibration file: refuses anything but a regular file (a FIFO, a
/// device or a directory is refused from its metadata, and the file is opened non-blocking and
/// checked again, so nothing can block the read) and anything larger than [`MAX_FILE_BYTES`]
/// (checked before and while reading). The error names the file and the reason.
pub(crate) fn read_guarded(path: &Path) -> Result<Vec<u8>, String> {
    use std::io::Read;
    if path == Path::new(STDIN_NAME) {
        return read_stdin();
    }
    let cannot = |e: std::io::Error| format!("cannot read `{}`: {e}", path.display());
    let not_regular = |t: std::fs::FileType| {
        format!(
            "cannot read `{}`: it is {}, not a regular file (plan and calibration files are regular files)",
            path.display(),
            file_type_name(t)
        )
    };
    let meta = std::fs::metadata(path).map_err(cannot)?;
    if !meta.is_file() {
        return Err(not_regular(meta.file_type()));
    }
    if meta.len() > MAX_FILE_BYTES as u64 {
        return Err(too_large(path, meta.len()));
    }
    let mut options = std::fs::OpenOptions::new();
    options.read(true);
    #[cfg(any(
        target_os = "linux",
        target_os = "macos",
        target_os = "ios",
        target_os = "freebsd"
    ))]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.custom_flags(O_NONBLOCK);
    }
    let file = options.open(path).map_err(cannot)?;
    let meta = file.metadata().map_err(cannot)?;
    if !meta.is_file() {
        return Err(not_regular(meta.file_type()));
    }
    let mut bytes = Vec::new();
    file.take(MAX_FILE_BYTES as u64 + 1)
        .read_to_end(&mut bytes)
        .map_err(cannot)?;
    if bytes.len() > MAX_FILE_BYTES {
        return Err(too_large(path, bytes.len() as u64));
    }
    Ok(bytes)
}

/// The name under which a file read from standard input is reported (`softcut validate -`); its
/// calibration paths are relative to the working directory.
pub const STDIN_NAME: &str = "<stdin>";

/// Standard input, read once to its end, at most [`MAX_FILE_BYTES`].
fn read_stdin() -> Result<Vec<u8>, String> {
    use std::io::Read;
    let mut bytes = Vec::new();
    std::io::stdin()
        .lock()
        .take(MAX_FILE_BYTES as u64 + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| format!("cannot read standard input: {e}"))?;
    if bytes.len() > MAX_FILE_BYTES {
        return Err(format!(
            "standard input is larger than the {MAX_FILE_BYTES} byte limit (plan and calibration files are small text files)"
        ));
    }
    Ok(bytes)
}

/// Refuse a file that is not a `kind` file at all, without quoting any of it: not a mapping,
/// none of its top-level keys a field of `kind`, or no `version`. (A file pointed at by mistake,
/// `/etc/passwd` say, must not have its first line printed in a diagnostic.)
fn of_kind(path: &Path, tree: &yaml::Node, kind: SchemaKind) -> Result<(), Diagnostic> {
    let schema = structural_schema(kind);
    let fields: Vec<&str> = schema
        .get("properties")
        .and_then(serde_json::Value::as_object)
        .map(|p| p.keys().map(String::as_str).collect())
        .unwrap_or_default();
    let what = kind.title();
    let not_kind = |why: String, help: String| {
        Err(diag(
            path,
            1,
            1,
            "",
            // The diagnostic names the file; the message does not, so that it reads the same
            // however the file was reached (given directly, or as `tasks/../calibrations/..`).
            format!("this file is not a softcut {what} file: {why} (nothing of it is quoted)"),
            Some(help),
        ))
    };
    let expected = format!("a {what} file is a mapping of: {}", fields.join(", "));
    match &tree.value {
        yaml::Value::Map(entries) => {
            if !entries
                .iter()
                .any(|(k, _)| fields.contains(&k.name.as_str()))
            {
                return not_kind(
                    format!("none of its top-level keys is a {what} field"),
                    expected,
                );
            }
            if !entries.iter().any(|(k, _)| k.name == "version") {
                return not_kind(
                    "it has no `version`".into(),
                    "softcut files declare their format: start with `version: 1`".into(),
                );
            }
            Ok(())
        }
        yaml::Value::Seq(_) => not_kind("expected a mapping, found a list".into(), expected),
        yaml::Value::Scalar { .. } => {
            not_kind("expected a mapping, found a scalar".into(), expected)
        }
    }
}

/// A file parsed as `T`.
pub(crate) enum Parsed<T> {
    Ok(T, yaml::Node),
    /// Structurally invalid; the tree is there (to salvage the sound sections).
    Structural(Vec<Diagnostic>, yaml::Node),
    /// Not YAML, or not a file of this kind.
    Fatal(Vec<Diagnostic>),
}

/// Check and deserialize the bytes of one file of `kind`.
pub(crate) fn parse_file<T: DeserializeOwned>(
    path: &Path,
    bytes: &[u8],
    kind: SchemaKind,
) -> Parsed<T> {
    let (tree, duplicate) = match yaml::parse_located(bytes) {
        Ok(v) => v,
        Err(e) => return Parsed::Fatal(vec![diag(path, e.line, e.column, "", e.message, e.help)]),
    };
    if let Err(d) = of_kind(path, &tree, kind) {
        return Parsed::Fatal(vec![d]);
    }
    if let Some(e) = duplicate {
        return Parsed::Fatal(vec![diag(
            path, e.line, e.column, &e.path, e.message, e.help,
        )]);
    }
    let schema = structural_schema(kind);
    let mut checker = check::Checker::new(&schema);
    let value = checker.check(&tree, &schema, "");
    if !checker.problems.is_empty() {
        let mut ds: Vec<Diagnostic> = checker
            .problems
            .into_iter()
            .map(|p| diag(path, p.line, p.column, &p.path, p.message, p.help))
            .collect();
        let mut dropped = Dropped::default();
        if let Some((line, column)) = checker.left_out_at {
            dropped.add(checker.left_out, Severity::Error, (line, column));
        }
        ds.extend(dropped.summary(path));
        return Parsed::Structural(ds, tree);
    }
    match serde_json::from_value::<T>(value) {
        Ok(v) => Parsed::Ok(v, tree),
        Err(e) => {
            let d = diag(path, tree.line, tree.column, "", format!("{e}"), None);
            Parsed::Structural(vec![d], tree)
        }
    }
}

/// Load a plan and every calibration it references, fully validated, in SI units.
/// Warnings do not fail the load; any error does, with every diagnostic found.
pub fn load(path: &Path) -> Result<Plan, Vec<Diagnostic>> {
    load_with_sources(path)
        .map(|l| l.plan)
        .map_err(|f| f.diagnostics)
}

/// [`load`], with the files as read (each once) and whether a failure is an unreadable plan.
pub fn load_with_sources(path: &Path) -> Result<Loaded, LoadFailure> {
    loaded_of(semantic::load_plan(path))
}

/// [`load_with_sources`] with the plan's calibration references resolved from `base` rather
/// than from the plan's own directory (`softcut diff` of a plan copied out of its repository).
pub fn load_with_sources_from(path: &Path, base: &Path) -> Result<Loaded, LoadFailure> {
    loaded_of(semantic::load_plan_from(path, base))
}

/// A plan given as text (`softcut tune`'s candidates), reported as `path`, its calibration
/// references resolved from `base`.
pub fn load_text_from(path: &Path, bytes: Vec<u8>, base: &Path) -> Result<Loaded, LoadFailure> {
    loaded_of(semantic::load_plan_text(path, bytes, base))
}

fn loaded_of(o: semantic::Outcome) -> Result<Loaded, LoadFailure> {
    match o.plan {
        Some(plan) => Ok(Loaded {
            plan,
            files: o.files,
        }),
        None => Err(LoadFailure {
            diagnostics: o.diagnostics,
            unreadable: o.unreadable,
        }),
    }
}

/// `plan::validate` of ARCHITECTURE.md: the same as [`validate_paths`].
pub fn validate(paths: &[PathBuf]) -> ValidationReport {
    validate_paths(paths)
}

/// The kind of a file from its yaml-language-server modeline (`$schema=.../<kind>.schema.json`
/// on the first line); plan when there is none.
pub fn kind_of_bytes(bytes: &[u8]) -> SchemaKind {
    let head = bytes.get(..256).unwrap_or(bytes);
    let text = String::from_utf8_lossy(head);
    let first = text.lines().next().unwrap_or_default();
    if !first.contains("yaml-language-server") {
        return SchemaKind::Plan;
    }
    SchemaKind::ALL
        .into_iter()
        .find(|k| first.contains(&format!("/{}.schema.json", k.name())))
        .unwrap_or(SchemaKind::Plan)
}

/// [`kind_of_bytes`] of a file (read with the loader's guards; plan when unreadable).
pub fn kind_of(path: &Path) -> SchemaKind {
    read_guarded(path)
        .map(|b| kind_of_bytes(&b))
        .unwrap_or(SchemaKind::Plan)
}

/// Validate plan files (and their calibrations); every problem of every file in one report.
/// A calibration file given directly (recognised by its modeline) is validated as such. Each
/// file is read once.
pub fn validate_paths(paths: &[PathBuf]) -> ValidationReport {
    let mut report = ValidationReport::default();
    for p in paths {
        let o = semantic::validate_path(p);
        if o.unreadable {
            report.unreadable.push(p.clone());
        }
        report.diagnostics.extend(o.diagnostics);
    }
    report
}
