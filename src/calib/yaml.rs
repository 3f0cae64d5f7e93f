//! A small reader for the YAML that camera calibration files use: OpenCV FileStorage YAML
//! (`%YAML:1.0`, which standard YAML parsers reject, and `!!opencv-matrix` tags) and ROS
//! `camera_info` files. It covers block mappings, flow sequences and flow mappings (which may
//! span lines), plain and quoted scalars, comments and tags, and reports the line of anything
//! else instead of guessing.

use thiserror::Error;

#[derive(Debug, Error, PartialEq, Eq)]
#[error("line {line}: {message}")]
pub struct YamlError {
    pub line: usize,
    pub message: String,
}

/// A parsed value with the line it started on and its tag, if any.
#[derive(Clone, Debug, PartialEq)]
pub struct Node {
    pub line: usize,
    pub tag: Option<String>,
    pub value: Value,
}

#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    Scalar(String),
    Seq(Vec<Node>),
    Map(Vec<(String, Node)>),
}

impl Node {
    /// The entry `key` of a mapping.
    pub fn get(&self, key: &str) -> Option<&Node> {
        match &self.value {
            Value::Map(entries) => entries.iter().find(|(k, _)| k == key).map(|(_, v)| v),
            _ => None,
        }
    }

    pub fn as_scalar(&self) -> Option<&str> {
        match &self.value {
            Value::Scalar(s) => Some(s),
            _ => None,
        }
    }

    pub fn as_seq(&self) -> Option<&[Node]> {
        match &self.value {
            Value::Seq(items) => Some(items),
            _ => None,
        }
    }
}

struct Line<'a> {
    number: usize,
    indent: usize,
    text: &'a str,
}

/// Parses a whole document whose top level is a mapping.
pub fn parse(source: &str) -> Result<Node, YamlError> {
    let mut lines = Vec::new();
    for (i, raw) in source.lines().enumerate() {
        let number = i + 1;
        let without_comment = strip_comment(raw);
        let trimmed = without_comment.trim_end();
        let content = trimmed.trim_start();
        if content.is_empty() || content.starts_with('%') || content == "---" || content == "..." {
            continue;
        }
        if trimmed.contains('\t') && trimmed.starts_with('\t') {
            return Err(YamlError {
                line: number,
                message: "tabs are not allowed for indentation".into(),
            });
        }
        lines.push(Line {
            number,
            indent: trimmed.len() - content.len(),
            text: content,
        });
    }
    let mut pos = 0;
    let root_indent = lines.first().map_or(0, |l| l.indent);
    let entries = parse_map(&lines, &mut pos, root_indent, 0)?;
    if let Some(line) = lines.get(pos) {
        return Err(YamlError {
            line: line.number,
            message: "unexpected indentation".into(),
        });
    }
    Ok(Node {
        line: 1,
        tag: None,
        value: Value::Map(entries),
    })
}

fn strip_comment(line: &str) -> &str {
    let mut quote = None;
    for (i, c) in line.char_indices() {
        match (quote, c) {
            (None, '"' | '\'') => quote = Some(c),
            (Some(q), c) if c == q => quote = None,
            (None, '#') if i == 0 || line[..i].ends_with([' ', '\t']) => return &line[..i],
            _ => {}
        }
    }
    line
}

fn parse_map(
    lines: &[Line<'_>],
    pos: &mut usize,
    indent: usize,
    depth: usize,
) -> Result<Vec<(String, Node)>, YamlError> {
    if depth > MAX_NESTING {
        return Err(YamlError {
            line: lines.get(*pos).map_or(0, |l| l.number),
            message: format!("nested more than {MAX_NESTING} levels deep"),
        });
    }
    let mut entries: Vec<(String, Node)> = Vec::new();
    while let Some(line) = lines.get(*pos) {
        if line.indent < indent {
            break;
        }
        if line.indent > indent {
            return Err(YamlError {
                line: line.number,
                message: "unexpected indentation".into(),
            });
        }
        let Some((key, rest)) = split_key(line.text) else {
            return Err(YamlError {
                line: line.number,
                message: format!("expected `key: value`, found `{}`", line.text),
            });
        };
        if entries.iter().any(|(k, _)| *k == key) {
            return Err(YamlError {
                line: line.number,
                message: format!("key `{key}` appears twice"),
            });
        }
        let number = line.number;
        *pos += 1;
        let (tag, rest) = split_tag(rest);
        let node = if rest.is_empty() {
            match lines.get(*pos) {
                Some(next) if next.indent > indent => {
                    let child_indent = next.indent;
                    Node {
                        line: next.number,
                        tag,
                        value: Value::Map(parse_map(lines, pos, child_indent, depth + 1)?),
                    }
                }
                _ => Node {
                    line: number,
                    tag,
                    value: Value::Scalar(String::new()),
                },
            }
        } else if rest.starts_with('[') || rest.starts_with('{') {
            let mut text = rest.to_string();
            while !brackets_balanced(&text)? {
                let Some(next) = lines.get(*pos) else {
                    return Err(YamlError {
                        line: number,
                        message: format!("unclosed bracket in the value of `{key}`"),
                    });
                };
                text.push(' ');
                text.push_str(next.text);
                *pos += 1;
            }
            let mut flow = Flow {
                chars: text.chars().collect(),
                i: 0,
                line: number,
                depth: depth + 1,
            };
            let mut value = flow.value()?;
            flow.skip_spaces();
            if flow.i != flow.chars.len() {
                return Err(YamlError {
                    line: number,
                    message: format!("unexpected text after the value of `{key}`"),
                });
            }
            value.tag = tag;
            value
        } else {
            Node {
                line: number,
                tag,
                value: Value::Scalar(unquote(rest)),
            }
        };
        entries.push((key, node));
    }
    Ok(entries)
}

fn split_key(text: &str) -> Option<(String, &str)> {
    let (key, rest) = if let Some(quoted) = text.strip_prefix('"') {
        let end = quoted.find('"')?;
        let after = quoted[end + 1..].strip_prefix(':')?;
        (quoted[..end].to_string(), after)
    } else {
        let colon = text
            .find(": ")
            .or_else(|| text.strip_suffix(':').map(|t| t.len()))?;
        (text[..colon].trim().to_string(), &text[colon + 1..])
    };
    if key.is_empty() || key.starts_with('-') {
        return None;
    }
    Some((key, rest.trim()))
}

fn split_tag(rest: &str) -> (Option<String>, &str) {
    if let Some(tagged) = rest.strip_prefix('!') {
        let end = tagged.find(' ').unwrap_or(tagged.len());
        let tag = tagged[..end].trim_start_matches('!').to_string();
        (Some(tag), tagged[end..].trim())
    } else {
        (None, rest)
    }
}

fn unquote(s: &str) -> String {
    let s = s.trim();
    for q in ['"', '\''] {
        if s.len() >= 2 && s.starts_with(q) && s.ends_with(q) {
            return s[1..s.len() - 1].to_string();
        }
    }
    s.to_string()
}

fn brackets_balanced(text: &str) -> Result<bool, YamlError> {
    let mut depth: i64 = 0;
    let mut quote = None;
    for c in text.chars() {
        match (quote, c) {
            (None, '"' | '\'') => quote = Some(c),
            (Some(q), c) if c == q => quote = None,
            (None, '[' | '{') => depth += 1,
            (None, ']' | '}') => depth -= 1,
            _ => {}
        }
    }
    Ok(depth <= 0)
}

/// Parser for one flow value (`[…]`, `{…}` or a scalar inside them).
struct Flow {
    chars: Vec<char>,
    i: usize,
    line: usize,
    /// Brackets open around the value being read.
    depth: usize,
}

/// Calibration files nest two or three levels; deeper nesting is refused before it can
/// exhaust the stack.
const MAX_NESTING: usize = 32;

impl Flow {
    fn error(&self, message: &str) -> YamlError {
        YamlError {
            line: self.line,
            message: message.to_string(),
        }
    }

    fn skip_spaces(&mut self) {
        while self.chars.get(self.i).is_some_and(|c| c.is_whitespace()) {
            self.i += 1;
        }
    }

    fn value(&mut self) -> Result<Node, YamlError> {
        self.depth += 1;
        let value = self.nested_value();
        self.depth -= 1;
        value
    }

    fn nested_value(&mut self) -> Result<Node, YamlError> {
        if self.depth > MAX_NESTING {
            return Err(self.error(&format!("nested more than {MAX_NESTING} levels deep")));
        }
        self.skip_spaces();
        let line = self.line;
        match self.chars.get(self.i) {
            Some('[') => {
                self.i += 1;
                let mut items = Vec::new();
                loop {
                    self.skip_spaces();
                    if self.chars.get(self.i) == Some(&']') {
                        self.i += 1;
                        break;
                    }
                    items.push(self.value()?);
                    self.skip_spaces();
                    match self.chars.get(self.i) {
                        Some(',') => self.i += 1,
                        Some(']') => {}
                        _ => return Err(self.error("expected `,` or `]` in a sequence")),
                    }
                }
                Ok(Node {
                    line,
                    tag: None,
                    value: Value::Seq(items),
                })
            }
            Some('{') => {
                self.i += 1;
                let mut entries = Vec::new();
                loop {
                    self.skip_spaces();
                    if self.chars.get(self.i) == Some(&'}') {
                        self.i += 1;
                        break;
                    }
                    let key = self.scalar(&[':'])?;
                    if self.chars.get(self.i) != Some(&':') {
                        return Err(self.error("expected `:` in a flow mapping"));
                    }
                    self.i += 1;
                    let value = self.value()?;
                    entries.push((key, value));
                    self.skip_spaces();
                    match self.chars.get(self.i) {
                        Some(',') => self.i += 1,
                        Some('}') => {}
                        _ => return Err(self.error("expected `,` or `}` in a mapping")),
                    }
                }
                Ok(Node {
                    line,
                    tag: None,
                    value: Value::Map(entries),
                })
            }
            Some(_) => Ok(Node {
                line,
                tag: None,
                value: Value::Scalar(self.scalar(&[',', ']', '}'])?),
            }),
            None => Err(self.error("value missing")),
        }
    }

    fn scalar(&mut self, stops: &[char]) -> Result<String, YamlError> {
        self.skip_spaces();
        let start = self.i;
        if let Some(&q) = self.chars.get(self.i).filter(|c| **c == '"' || **c == '\'') {
            self.i += 1;
            while self.chars.get(self.i).is_some_and(|c| *c != q) {
                self.i += 1;
            }
            if self.i >= self.chars.len() {
                return Err(self.error("unclosed quote"));
            }
            self.i += 1;
            return Ok(self.chars[start + 1..self.i - 1].iter().collect());
        }
        while self.chars.get(self.i).is_some_and(|c| !stops.contains(c)) {
            self.i += 1;
        }
        Ok(self.chars[start..self.i]
            .iter()
            .collect::<String>()
            .trim()
            .to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn opencv_matrix_with_multiline_data_parses() {
        let doc = "%YAML:1.0\nM1: !!opencv-matrix\n   rows: 1\n   cols: 3\n   dt: d\n   data: [ 1., 2.5,\n       -3e-2 ]\nname: \"x\" # comment\n";
        let root = parse(doc).unwrap();
        let m1 = root.get("M1").unwrap();
        assert_eq!(m1.tag.as_deref(), Some("opencv-matrix"));
        let data = m1.get("data").unwrap().as_seq().unwrap();
        let values: Vec<&str> = data.iter().map(|n| n.as_scalar().unwrap()).collect();
        assert_eq!(values, ["1.", "2.5", "-3e-2"]);
        assert_eq!(root.get("name").unwrap().as_scalar(), Some("x"));
    }

    #[test]
    fn flow_mappings_and_nested_sequences_parse() {
        let root = parse("a: {fx: 1.5, d: [1, 2]}\nb: [[1, 2], [3]]\n").unwrap();
        let a = root.get("a").unwrap();
        assert_eq!(a.get("fx").unwrap().as_scalar(), Some("1.5"));
        assert_eq!(a.get("d").unwrap().as_seq().unwrap().len(), 2);
        assert_eq!(
            root.get("b").unwrap().as_seq().unwrap()[1]
                .as_seq()
                .unwrap()
                .len(),
            1
        );
    }

    #[test]
    fn errors_carry_the_line_number() {
        let err = parse("a: 1\nthis is not yaml\n").unwrap_err();
        assert_eq!(err.line, 2);
        let err = parse("a: [1, 2\n").unwrap_err();
        assert_eq!(err.line, 1);
        let err = parse("a: 1\na: 2\n").unwrap_err();
        assert!(err.message.contains("twice"));
    }
}
