//! Guarded YAML reading into a located tree: every node keeps the line and column where it starts.
//!
//! Hostile input is refused before or while parsing: files over [`MAX_BYTES`], NUL bytes or other
//! binary control characters, nesting deeper than [`MAX_DEPTH`], more than [`MAX_NODES`] nodes, and
//! any alias (plans never need them; refusing them removes alias-expansion bombs entirely).

use std::cell::Cell;
use std::collections::HashSet;
use std::rc::Rc;

use yaml_rust2::parser::{Event, MarkedEventReceiver, Parser};
use yaml_rust2::scanner::{Marker, TScalarStyle};

/// Largest plan or calibration file read (1 MiB).
pub const MAX_BYTES: usize = 1 << 20;
/// Deepest nesting of mappings and sequences.
pub const MAX_DEPTH: usize = 32;
/// Most nodes in one document.
pub const MAX_NODES: usize = 100_000;
/// Most bytes the scanner may read for one event: the longest scalar, or flow collection (whose
/// tokens the scanner queues until its end), a file may hold.
pub const MAX_LOOKAHEAD: usize = 64 << 10;

/// A YAML value with its position (1-based line and column).
#[derive(Debug, Clone, PartialEq)]
pub struct Node {
    pub line: usize,
    pub column: usize,
    pub value: Value,
}

#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// A scalar with its text and whether it was quoted (quoted scalars are always strings).
    Scalar {
        text: String,
        quoted: bool,
    },
    Seq(Vec<Node>),
    /// Keys in file order, with the key's own position.
    Map(Vec<(Key, Node)>),
}

#[derive(Debug, Clone, PartialEq)]
pub struct Key {
    pub name: String,
    pub line: usize,
    pub column: usize,
}

/// A problem found while reading YAML, with its position.
#[derive(Debug, Clone, PartialEq)]
pub struct YamlError {
    pub line: usize,
    pub column: usize,
    /// The field path the problem is at (`force.k_z`), when it is about a field (a duplicate
    /// key); empty for syntax errors.
    pub path: String,
    pub message: String,
    pub help: Option<String>,
}

impl YamlError {
    fn at(line: usize, column: usize, message: impl Into<String>, help: Option<&str>) -> Self {
        YamlError {
            line,
            column,
            path: String::new(),
            message: message.into(),
            help: help.map(str::to_string),
        }
    }
}

enum Frame {
    Seq(Node),
    /// A mapping, the key waiting for its value, and the keys seen (duplicates found in O(1)).
    Map(Node, Option<Key>, HashSet<String>),
}

struct Builder {
    stack: Vec<Frame>,
    root: Option<Node>,
    documents: usize,
    nodes: usize,
    error: Option<YamlError>,
    /// The first duplicate key: reported after the caller has seen the tree (it quotes the key).
    duplicate: Option<YamlError>,
}

fn set_error(slot: &mut Option<YamlError>, e: YamlError) {
    if slot.is_none() {
        *slot = Some(e);
    }
}

fn pos(m: &Marker) -> (usize, usize) {
    (m.line().max(1), m.col() + 1)
}

/// The field path (`force.k_z`, `passages.depths[2]`) of key `name` in the innermost mapping of
/// `stack`: each enclosing mapping's pending key, each enclosing list's next index.
fn field_path(stack: &[Frame], name: &str) -> String {
    let mut path = String::new();
    for frame in stack {
        match frame {
            Frame::Map(_, Some(key), _) => {
                if !path.is_empty() {
                    path.push('.');
                }
                path.push_str(&key.name);
            }
            Frame::Map(_, None, _) => {}
            Frame::Seq(seq) => {
                let i = match &seq.value {
                    Value::Seq(items) => items.len(),
                    _ => 0,
                };
                path.push_str(&format!("[{i}]"));
            }
        }
    }
    if !path.is_empty() {
        path.push('.');
    }
    path.push_str(name);
    path
}

impl Builder {
    fn fail(&mut self, e: YamlError) {
        if self.error.is_none() {
            self.error = Some(e);
        }
    }

    fn push_value(&mut self, node: Node) {
        match self.stack.last_mut() {
            None => {
                if self.root.is_none() {
                    self.root = Some(node);
                }
            }
            Some(Frame::Seq(seq)) => {
                if let Value::Seq(items) = &mut seq.value {
                    items.push(node);
                }
            }
            Some(Frame::Map(map, pending, seen)) => match pending.take() {
                None => {
                    let name = match &node.value {
                        Value::Scalar { text, .. } => text.clone(),
                        _ => {
                            let (l, c) = (node.line, node.column);
                            set_error(
                                &mut self.error,
                                YamlError::at(
                                    l,
                                    c,
                                    "a mapping key must be a plain name",
                                    Some("write keys as `name: value`"),
                                ),
                            );
                            return;
                        }
                    };
                    let duplicate = !seen.insert(name.clone()) && self.duplicate.is_none();
                    *pending = Some(Key {
                        name: name.clone(),
                        line: node.line,
                        column: node.column,
                    });
                    if duplicate {
                        let mut e = YamlError::at(
                            node.line,
                            node.column,
                            format!("duplicate key `{name}`"),
                            Some("each field may appear once; remove one of them"),
                        );
                        // The enclosing frames give the path; the innermost is this mapping.
                        let outer = self.stack.len().saturating_sub(1);
                        e.path = field_path(self.stack.get(..outer).unwrap_or_default(), &name);
                        self.duplicate = Some(e);
                    }
                }
                Some(key) => {
                    if let Value::Map(entries) = &mut map.value {
                        entries.push((key, node));
                    }
                }
            },
        }
    }
}

impl MarkedEventReceiver for Builder {
    fn on_event(&mut self, ev: Event, mark: Marker) {
        if self.error.is_some() {
            return;
        }
        let (line, column) = pos(&mark);
        match ev {
            Event::DocumentStart => {
                self.documents += 1;
                if self.documents > 1 {
                    self.fail(YamlError::at(
                        line,
                        column,
                        "more than one YAML document in the file",
                        Some("a plan or calibration file holds exactly one document; remove the extra `---`"),
                    ));
                }
            }
            Event::Alias(_) => self.fail(YamlError::at(
                line,
                column,
                "YAML aliases (`*name`) are not allowed",
                Some("write the value out in full"),
            )),
            Event::Scalar(text, style, anchor, _tag) => {
                if anchor > 0 {
                    self.fail(YamlError::at(
                        line,
                        column,
                        "YAML anchors (`&name`) are not allowed",
                        Some("remove the anchor"),
                    ));
                    return;
                }
                self.nodes += 1;
                let quoted = !matches!(style, TScalarStyle::Plain);
                self.push_value(Node {
                    line,
                    column,
                    value: Value::Scalar { text, quoted },
                });
            }
            Event::SequenceStart(anchor, _) | Event::MappingStart(anchor, _) => {
                if anchor > 0 {
                    self.fail(YamlError::at(
                        line,
                        column,
                        "YAML anchors (`&name`) are not allowed",
                        Some("remove the anchor"),
                    ));
                    return;
                }
                self.nodes += 1;
                if self.stack.len() >= MAX_DEPTH {
                    self.fail(YamlError::at(
                        line,
                        column,
                        format!("nesting deeper than {MAX_DEPTH} levels"),
                        None,
                    ));
                    return;
                }
                let is_seq = matches!(ev, Event::SequenceStart(..));
                let node = Node {
                    line,
                    column,
                    value: if is_seq {
                        Value::Seq(Vec::new())
                    } else {
                        Value::Map(Vec::new())
                    },
                };
                self.stack.push(if is_seq {
                    Frame::Seq(node)
                } else {
                    Frame::Map(node, None, HashSet::new())
                });
            }
            Event::SequenceEnd | Event::MappingEnd => {
                if let Some(frame) = self.stack.pop() {
                    let mut node = match frame {
                        Frame::Seq(n) | Frame::Map(n, _, _) => n,
                    };
                    // A block mapping's start event sits after its first key: use the key.
                    if let Value::Map(entries) = &node.value {
                        if let Some((k, _)) = entries.first() {
                            (node.line, node.column) = (k.line, k.column);
                        }
                    }
                    self.push_value(node);
                }
            }
            _ => {}
        }
        if self.nodes > MAX_NODES {
            self.fail(YamlError::at(
                line,
                column,
                format!("more than {MAX_NODES} values in one file"),
                None,
            ));
        }
    }
}

/// Read `bytes` as one YAML document into a located tree, refusing hostile input.
pub fn parse(bytes: &[u8]) -> Result<Node, YamlError> {
    match parse_located(bytes)? {
        (_, Some(duplicate)) => Err(duplicate),
        (tree, None) => Ok(tree),
    }
}

/// [`parse`], but a duplicate key does not fail it: the tree comes back with the first
/// duplicate's error (which quotes the key), for the caller to report once it knows the file is
/// of the kind it expects.
pub fn parse_located(bytes: &[u8]) -> Result<(Node, Option<YamlError>), YamlError> {
    if bytes.len() > MAX_BYTES {
        return Err(YamlError::at(
            1,
            1,
            format!(
                "file is {} bytes, larger than the {} byte limit",
                bytes.len(),
                MAX_BYTES
            ),
            Some("plan and calibration files are small text files"),
        ));
    }
    let text = match std::str::from_utf8(bytes) {
        Ok(t) => t,
        Err(e) => {
            let (l, c) = line_col(bytes, e.valid_up_to());
            return Err(YamlError::at(
                l,
                c,
                "file is not UTF-8 text",
                Some("is this a binary file?"),
            ));
        }
    };
    if let Some(i) = text
        .bytes()
        .position(|b| b == 0 || (b < 0x20 && b != b'\n' && b != b'\r' && b != b'\t'))
    {
        let (l, c) = line_col(bytes, i);
        return Err(YamlError::at(
            l,
            c,
            "file contains binary control characters",
            Some("plan and calibration files are plain text"),
        ));
    }
    // The scanner keeps flow-level state per nesting level: refuse absurd bracket runs early.
    let mut flow_depth = 0usize;
    for (i, b) in text.bytes().enumerate() {
        match b {
            b'[' | b'{' => {
                flow_depth += 1;
                if flow_depth > MAX_DEPTH {
                    let (l, c) = line_col(bytes, i);
                    return Err(YamlError::at(
                        l,
                        c,
                        format!("nesting deeper than {MAX_DEPTH} levels"),
                        None,
                    ));
                }
            }
            b']' | b'}' => flow_depth = flow_depth.saturating_sub(1),
            b'\n' => {}
            _ => {}
        }
    }
    let mut b = Builder {
        stack: Vec::new(),
        root: None,
        documents: 0,
        nodes: 0,
        error: None,
        duplicate: None,
    };
    // The parser's events are driven here, one at a time, rather than through `Parser::load`:
    // that recurses once per nesting level (a `- - - ...` line 20 000 deep overflows the stack
    // before the builder can refuse it) and asserts on its input. Here the first problem the
    // builder finds (too deep, too many values, a second document, an alias) ends the parse, so
    // neither the stack nor the heap grows past the limits.
    //
    // The scanner reads ahead, unbounded, while a token might still turn out to be a mapping key:
    // inside a flow collection that is to its end, every token of it queued (`[0,0,...]` over
    // 1 MiB queues about 100 MiB of tokens). So the scanner reads through [`Metered`], which
    // ends its input [`MAX_LOOKAHEAD`] bytes past where the event being produced started.
    let meter = Rc::new(Meter::default());
    let mut parser = Parser::new(Metered {
        chars: text.chars(),
        meter: Rc::clone(&meter),
    });
    loop {
        let start = meter.read.get();
        meter.limit.set(start.saturating_add(MAX_LOOKAHEAD));
        let next = parser.next_token();
        if meter.cut.get() {
            let (l, c) = line_col(bytes, start);
            return Err(YamlError::at(
                l,
                c,
                format!(
                    "a single value or flow collection (`[...]`, `{{...}}`) longer than {MAX_LOOKAHEAD} bytes"
                ),
                Some("plan and calibration values are short; write a long list in block style, one `- item` a line"),
            ));
        }
        match next {
            Ok((Event::StreamEnd, _)) => break,
            Ok((ev, mark)) => {
                b.on_event(ev, mark);
                if let Some(err) = b.error.take() {
                    return Err(err);
                }
            }
            Err(e) => {
                if let Some(err) = b.error.take() {
                    return Err(err);
                }
                return Err(scan_error(&e));
            }
        }
    }
    if let Some(err) = b.error {
        return Err(err);
    }
    let root = b.root.ok_or_else(|| {
        YamlError::at(
            1,
            1,
            "the file is empty",
            Some("start from tasks/foam-block.yaml"),
        )
    })?;
    Ok((root, b.duplicate))
}

/// How far the scanner has read, and where its input ends for now.
#[derive(Default)]
struct Meter {
    /// Bytes of the text read so far.
    read: Cell<usize>,
    /// The scanner's input ends here (for the event being produced).
    limit: Cell<usize>,
    /// Set when the input was ended at `limit` rather than at the end of the text.
    cut: Cell<bool>,
}

/// The text as the scanner reads it, ending at the meter's limit.
struct Metered<'a> {
    chars: std::str::Chars<'a>,
    meter: Rc<Meter>,
}

impl Iterator for Metered<'_> {
    type Item = char;
    fn next(&mut self) -> Option<char> {
        let read = self.meter.read.get();
        if read >= self.meter.limit.get() {
            if !self.chars.as_str().is_empty() {
                self.meter.cut.set(true);
            }
            return None;
        }
        let c = self.chars.next()?;
        self.meter.read.set(read + c.len_utf8());
        Some(c)
    }
}

/// A yaml-rust2 scan or parse error, located.
fn scan_error(e: &yaml_rust2::ScanError) -> YamlError {
    let (l, c) = pos(e.marker());
    if e.info().contains("anchor") {
        return YamlError::at(
            l,
            c,
            "YAML aliases (`*name`) are not allowed",
            Some("write the value out in full"),
        );
    }
    YamlError::at(l, c, format!("YAML syntax: {}", e.info()), None)
}

fn line_col(bytes: &[u8], index: usize) -> (usize, usize) {
    let before = bytes.get(..index).unwrap_or(bytes);
    let line = before.iter().filter(|&&b| b == b'\n').count() + 1;
    let col = before.iter().rev().take_while(|&&b| b != b'\n').count() + 1;
    (line, col)
}

impl Node {
    /// The node at a field path like `passages.depths[2]`, if present.
    pub fn at_path(&self, path: &str) -> Option<&Node> {
        let mut node = self;
        for part in split_path(path) {
            node = match (part, &node.value) {
                (PathPart::Key(k), Value::Map(entries)) => {
                    &entries.iter().find(|(key, _)| key.name == k)?.1
                }
                (PathPart::Index(i), Value::Seq(items)) => items.get(i)?,
                _ => return None,
            };
        }
        Some(node)
    }

    /// Line and column of the deepest existing node along `path` (the parent if the field is
    /// missing), so every diagnostic has a position.
    pub fn locate(&self, path: &str) -> (usize, usize) {
        let mut node = self;
        for part in split_path(path) {
            let next = match (part, &node.value) {
                (PathPart::Key(k), Value::Map(entries)) => {
                    entries.iter().find(|(key, _)| key.name == k).map(|e| &e.1)
                }
                (PathPart::Index(i), Value::Seq(items)) => items.get(i),
                _ => None,
            };
            match next {
                Some(n) => node = n,
                None => break,
            }
        }
        (node.line, node.column)
    }
}

enum PathPart<'a> {
    Key(&'a str),
    Index(usize),
}

fn split_path(path: &str) -> Vec<PathPart<'_>> {
    let mut out = Vec::new();
    for seg in path.split('.').filter(|s| !s.is_empty()) {
        let (name, rest) = match seg.find('[') {
            Some(i) => seg.split_at(i),
            None => (seg, ""),
        };
        if !name.is_empty() {
            out.push(PathPart::Key(name));
        }
        for idx in rest.split('[').filter(|s| !s.is_empty()) {
            if let Ok(i) = idx.trim_end_matches(']').parse() {
                out.push(PathPart::Index(i));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_positions() {
        let n = parse(b"a: 1\nb:\n  c: [1, 2]\n  d: x\n").unwrap_or_else(|e| panic!("{e:?}"));
        assert_eq!(n.locate("a"), (1, 4));
        assert_eq!(n.locate("b.c[1]"), (3, 10));
        assert_eq!(n.locate("b.d"), (4, 6));
        assert_eq!(n.locate("b.missing"), (3, 3));
    }

    #[test]
    fn refuses_hostile_input() {
        assert!(parse(b"a: &x [1]\nb: *x\n").is_err());
        assert!(parse(b"a: \x00\x01").is_err());
        let deep = "[".repeat(10_000);
        assert!(parse(deep.as_bytes()).is_err());
        // Block nesting is refused at the limit, on a test thread's small stack (no recursion).
        let e = parse(("- ".repeat(30_000) + "1\n").as_bytes()).err();
        assert!(e.is_some_and(|e| e.line == 1 && e.message.contains("deeper than 32")));
        // The value limit ends the parse.
        let many = "- 0\n".repeat(MAX_NODES + 10);
        let e = parse(many.as_bytes()).err();
        assert!(e.is_some_and(|e| e.line == MAX_NODES && e.message.contains("more than")));
        // So does a flow collection the scanner would queue whole.
        let flow = format!("\n[{}0]\n", "0,".repeat(MAX_LOOKAHEAD));
        let e = parse(flow.as_bytes()).err();
        assert!(
            e.as_ref()
                .is_some_and(|e| e.line == 2 && e.message.contains("longer than")),
            "{e:?}"
        );
        // A long scalar within the bound is read whole.
        let long = format!("a: \"{}\"\n", "x".repeat(MAX_LOOKAHEAD - 100));
        assert!(parse(long.as_bytes()).is_ok());
        assert!(parse(&vec![b' '; MAX_BYTES + 1]).is_err());
        let e = parse(b"a: 1\na: 2\n").err();
        assert_eq!(
            e.map(|e| (e.line, e.column, e.path)),
            Some((2, 1, "a".into()))
        );
    }

    #[test]
    fn a_duplicate_key_names_its_field_path() {
        let text = b"x: 1\nforce:\n  k_z: 1\n  k_z: 2\nl:\n  - a: 1\n  - {b: 1, b: 2}\n";
        let e = parse(text).err();
        assert_eq!(
            e.map(|e| (e.line, e.column, e.path)),
            Some((4, 3, "force.k_z".into()))
        );
        let e = parse(b"l:\n  - a: 1\n  - {b: 1, b: 2}\n").err();
        assert_eq!(
            e.map(|e| (e.line, e.column, e.path)),
            Some((3, 12, "l[1].b".into()))
        );
    }
}
