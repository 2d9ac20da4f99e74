//! The spec file: a human-written TOML file that declares a mechanism by its energies.
//!
//! ```toml
//! name = "pendulum"
//! doc = "A point mass on a massless rod."
//! coordinates = ["theta"]            # velocities are named theta_dot; or, with its kind,
//!                                    # [{ name = "theta", kind = "angle" }]
//!
//! [parameters]
//! m = { value = 0.1, unit = "kg", doc = "mass" }
//! l = { value = 0.3, unit = "m" }
//! g = { value = 9.81, unit = "m/s^2" }
//! J = { expr = "m*l^2", unit = "kg m^2", doc = "derived: inertia about the pivot" }
//!
//! [energy]
//! kinetic = "J*theta_dot^2/2"
//! potential = "m*g*l*(1 - cos(theta))"
//!
//! [damping]                          # viscous, generalized force -b * q_dot
//! theta = "0.001"
//!
//! [inputs]                           # each input is a generalized force on one coordinate
//! tau = "theta"
//!
//! [disturbances]
//! w = "theta"
//!
//! [outputs]                          # y(q, q_dot, u): an expression, or a table
//! bob_height = { expr = "-l*cos(theta)", unit = "m", doc = "height of the mass above the pivot" }
//! speed = "l*theta_dot"
//! ```
//!
//! The total energy `T + V` is always output 0 under the name `energy`; the `[outputs]` follow in
//! the order they are written. Output expressions may use the parameters, the coordinates, the
//! velocities and the inputs (not the disturbances, which are not measured).
//!
//! # Coordinate kinds
//!
//! Each coordinate is an `angle` (the model is `2*pi`-periodic in it: a controller may wrap it
//! and track its branch) or `linear` (a length, or an angle that must not be wrapped). An entry of
//! `coordinates` is a name, or a table `{ name = "s", kind = "linear" }`. A plain name gets its
//! kind by a rule, applied by the derivation (which reads the parsed expressions): `angle`
//! if the coordinate occurs in the energies, the damping or the outputs, and every occurrence is
//! inside `sin`, `cos` or `tan` of an argument whose derivative with respect to it is an integer
//! constant (`cos(phi)`, `sin(2*phi - theta)`: adding `2*pi` changes nothing); otherwise `linear`
//! (also when it occurs nowhere, a cyclic coordinate such as a motor's angle: the rule cannot
//! tell, and not wrapping is the safe side). Give the kind explicitly when the rule's answer is
//! not the one meant.
//!
//! A table entry may also give the coordinate's range, `{ name = "r", kind = "linear", range =
//! [0.05, 1.5] }` (two finite numbers, `lo < hi`): the configurations the mechanism can be in.
//! The derivation checks the mass matrix and the potential energy at sampled configurations,
//! over `[-pi, pi]` for a coordinate without a range; with one, over the range (a polar
//! radius, whose mass matrix is singular only at `r = 0`, needs it). Nothing else reads it.
//!
//! Every error names the file, the line and column, and the field. The declarations' errors
//! (this module) and the expressions' (the parse stage) are reported together; the few that
//! only the derivation can find (a mass matrix that is not positive definite, a derived mass
//! that is not positive, an expression too deep once derived parameters are substituted) come
//! once those are fixed.

use serde::Deserialize;
use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::ops::Range;
use toml::Spanned;

/// One error in a spec file, with its position.
#[derive(Clone, Debug, PartialEq)]
pub struct SpecError {
    /// The file as given (relative path or a label).
    pub file: String,
    /// 1-based line; 0 for the file as a whole (it could not be read).
    pub line: usize,
    /// 1-based column (in characters).
    pub column: usize,
    /// The field the error belongs to, e.g. `energy.kinetic` or `parameters.m1`.
    pub field: String,
    /// What is wrong.
    pub message: String,
}

impl fmt::Display for SpecError {
    /// `file:line:column: field: message`, or `file: message` for an error of the file as a
    /// whole (line 0: it could not be read), without a made-up place.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.line == 0 {
            return write!(f, "{}: {}", self.file, self.message);
        }
        write!(
            f,
            "{}:{}:{}: {}: {}",
            self.file, self.line, self.column, self.field, self.message
        )
    }
}

/// All errors found in one spec file (never empty).
#[derive(Clone, Debug, PartialEq)]
pub struct SpecErrors(pub Vec<SpecError>);

impl fmt::Display for SpecErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, e) in self.0.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{e}")?;
        }
        Ok(())
    }
}

impl std::error::Error for SpecErrors {}

/// Where a spec's text came from, to turn byte offsets into `line:column`.
#[derive(Clone, Debug)]
pub struct Source {
    /// The file name used in messages.
    pub file: String,
    /// The whole text.
    pub text: String,
}

impl Source {
    /// 1-based `(line, column)` of a byte offset.
    pub fn line_col(&self, offset: usize) -> (usize, usize) {
        let mut offset = offset.min(self.text.len());
        while !self.text.is_char_boundary(offset) {
            offset -= 1;
        }
        let before = &self.text[..offset];
        let line = before.matches('\n').count() + 1;
        let line_start = before.rfind('\n').map_or(0, |i| i + 1);
        let column = self.text[line_start..offset].chars().count() + 1;
        (line, column)
    }

    fn error(&self, offset: usize, field: &str, message: impl Into<String>) -> SpecError {
        let (line, column) = self.line_col(offset);
        SpecError {
            file: self.file.clone(),
            line,
            column,
            field: field.to_string(),
            message: message.into(),
        }
    }

    /// A string value of the file as a [`Located`] expression.
    fn locate(&self, s: Spanned<String>, field: &str) -> Located {
        let span = s.span();
        let offset = self.string_content_start(&span);
        let basic = self
            .text
            .get(span.start..)
            .is_some_and(|r| r.starts_with('"'));
        let text = s.into_inner();
        Located {
            shifts: escape_shifts(&self.text, offset, &text, basic),
            offset,
            text,
            field: field.to_string(),
        }
    }

    /// Byte offset of the first character of a string value's contents, given the span of the
    /// TOML string (which includes its quotes).
    fn string_content_start(&self, span: &Range<usize>) -> usize {
        let Some(raw) = self.text.get(span.start..span.end.min(self.text.len())) else {
            return span.start.min(self.text.len());
        };
        if raw.starts_with("\"\"\"") || raw.starts_with("'''") {
            let after = span.start + 3;
            let rest = &self.text[after..];
            if rest.starts_with("\r\n") {
                after + 2
            } else if rest.starts_with('\n') {
                after + 1
            } else {
                after
            }
        } else {
            span.start + 1
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSpec {
    name: Spanned<String>,
    #[serde(default)]
    doc: Option<String>,
    coordinates: Spanned<Vec<Spanned<RawCoordinate>>>,
    #[serde(default)]
    parameters: BTreeMap<Spanned<String>, Spanned<RawParam>>,
    energy: Spanned<RawEnergy>,
    #[serde(default)]
    damping: BTreeMap<Spanned<String>, Spanned<String>>,
    #[serde(default)]
    inputs: BTreeMap<Spanned<String>, Spanned<String>>,
    #[serde(default)]
    disturbances: BTreeMap<Spanned<String>, Spanned<String>>,
    #[serde(default)]
    outputs: BTreeMap<Spanned<String>, Spanned<RawOutput>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawParam {
    #[serde(default)]
    value: Option<Spanned<f64>>,
    #[serde(default)]
    expr: Option<Spanned<String>>,
    #[serde(default)]
    unit: Option<String>,
    #[serde(default)]
    doc: Option<String>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEnergy {
    kinetic: Spanned<String>,
    potential: Spanned<String>,
}

/// An expression string with the byte offset of its first character in the spec file.
#[derive(Clone, Debug, PartialEq)]
pub struct Located {
    /// The expression text.
    pub text: String,
    /// Byte offset of `text` in the file.
    pub offset: usize,
    /// The field it was given in.
    pub field: String,
    /// Where the mapping from `text` to the file changes (after each escape such as `\"` or
    /// `\u00e9`): `(offset in text, offset in the file)`, increasing. Empty: `text` is the
    /// file's bytes from `offset` on.
    shifts: Vec<(usize, usize)>,
}

impl Located {
    /// The file's byte offset of byte `at` of `text` (escapes in the TOML string taken into
    /// account, so an error's column is the column in the file).
    pub fn file_offset(&self, at: usize) -> usize {
        match self.shifts.iter().rev().find(|(t, _)| *t <= at) {
            Some(&(t, f)) => f + (at - t),
            None => self.offset + at,
        }
    }
}

/// The shifts of [`Located`] for a TOML string whose contents start at byte `start` of `file`
/// and decode to `text`. Walks the raw contents and the decoded text side by side; where they
/// cannot be matched (never expected) the rest maps linearly from the last matched point.
fn escape_shifts(file: &str, start: usize, text: &str, basic: bool) -> Vec<(usize, usize)> {
    let mut shifts = Vec::new();
    let Some(raw) = file.get(start..) else {
        return shifts;
    };
    let (mut i, mut j) = (0usize, 0usize);
    while j < text.len() {
        let (Some(rc), Some(tc)) = (raw[i..].chars().next(), text[j..].chars().next()) else {
            break;
        };
        if rc == '\\' && basic {
            let next = raw[i + 1..].chars().next();
            let skip = match next {
                Some('u') => 6,
                Some('U') => 10,
                Some('x') => 4,
                Some(c) if c == ' ' || c == '\t' || c == '\n' || c == '\r' => {
                    // A line-ending backslash: it and all whitespace up to the next
                    // non-whitespace character produce nothing.
                    let rest = &raw[i + 1..];
                    let ws: usize = rest
                        .chars()
                        .take_while(|c| c.is_whitespace())
                        .map(char::len_utf8)
                        .sum();
                    i += 1 + ws;
                    shifts.push((j, start + i));
                    continue;
                }
                Some(c) => 1 + c.len_utf8(),
                None => break,
            };
            if i + skip > raw.len() || !raw.is_char_boundary(i + skip) {
                break;
            }
            i += skip;
            j += tc.len_utf8();
            shifts.push((j, start + i));
        } else if rc == '\r' && tc == '\n' && raw[i..].starts_with("\r\n") {
            i += 2;
            j += 1;
            shifts.push((j, start + i));
        } else if rc == tc {
            i += rc.len_utf8();
            j += tc.len_utf8();
        } else {
            break;
        }
    }
    shifts
}

/// What kind of physical quantity a parameter's unit says it is (used for sanity checks).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Quantity {
    /// Unit `kg`: must be positive.
    Mass,
    /// Unit `kg m^2`: must be positive.
    Inertia,
    /// Anything else.
    Other,
}

impl Quantity {
    /// Classifies a unit string.
    pub fn of_unit(unit: &str) -> Quantity {
        let compact: String = unit
            .chars()
            .filter(|c| !c.is_whitespace() && *c != '*' && *c != '.')
            .collect();
        match compact.as_str() {
            "kg" => Quantity::Mass,
            "kgm^2" | "kgm2" | "kgm²" => Quantity::Inertia,
            _ => Quantity::Other,
        }
    }
}

/// A parameter given by value.
#[derive(Clone, Debug, PartialEq)]
pub struct Parameter {
    /// Its name (a Rust identifier).
    pub name: String,
    /// The value.
    pub value: f64,
    /// The unit as written.
    pub unit: String,
    /// Free text.
    pub doc: String,
    /// Byte offset of the declaration.
    pub offset: usize,
}

/// A parameter defined by an expression of earlier parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct Derived {
    /// Its name.
    pub name: String,
    /// The defining expression.
    pub expr: Located,
    /// The unit as written.
    pub unit: String,
    /// Free text.
    pub doc: String,
}

/// What kind of quantity a generalized coordinate is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CoordinateKind {
    /// An angle in radians: the model is `2*pi`-periodic in it (it may be wrapped).
    Angle,
    /// Anything else: a length, or an angle that must not be wrapped.
    Linear,
}

impl CoordinateKind {
    /// The name used in spec files: `angle` or `linear`.
    pub fn name(self) -> &'static str {
        match self {
            CoordinateKind::Angle => "angle",
            CoordinateKind::Linear => "linear",
        }
    }

    /// The kind a spec file names, if any.
    pub fn from_name(name: &str) -> Option<CoordinateKind> {
        [CoordinateKind::Angle, CoordinateKind::Linear]
            .into_iter()
            .find(|k| k.name() == name)
    }
}

impl fmt::Display for CoordinateKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A `coordinates` entry as written: `"name"` or `{ name = "...", kind = "..." }`.
enum RawCoordinate {
    Name(String),
    Table {
        name: Option<Spanned<String>>,
        kind: Option<Spanned<String>>,
        range: Option<Spanned<Vec<f64>>>,
    },
}

impl<'de> Deserialize<'de> for RawCoordinate {
    fn deserialize<D: serde::Deserializer<'de>>(de: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = RawCoordinate;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a coordinate name or a table { name, kind, range }")
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<RawCoordinate, E> {
                Ok(RawCoordinate::Name(v.to_string()))
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                mut map: A,
            ) -> Result<RawCoordinate, A::Error> {
                let (mut name, mut kind, mut range) = (None, None, None);
                while let Some(key) = map.next_key::<String>()? {
                    match key.as_str() {
                        "name" => name = Some(map.next_value::<Spanned<String>>()?),
                        "kind" => kind = Some(map.next_value::<Spanned<String>>()?),
                        "range" => range = Some(map.next_value::<Spanned<Vec<f64>>>()?),
                        other => {
                            return Err(serde::de::Error::unknown_field(
                                other,
                                &["name", "kind", "range"],
                            ))
                        }
                    }
                }
                Ok(RawCoordinate::Table { name, kind, range })
            }
        }
        de.deserialize_any(V)
    }
}

/// A checked spec: names resolved, in declaration order.
#[derive(Clone, Debug)]
pub struct Spec {
    /// Where the text came from.
    pub source: Source,
    /// Model name (a Rust identifier).
    pub name: String,
    /// Free text.
    pub doc: String,
    /// Generalized coordinates `q`; the velocity of `q` is named `q_dot`.
    pub coordinates: Vec<String>,
    /// Each coordinate's kind as the spec gives it (`None`: a plain name, whose kind the rule of
    /// the [module docs](self#coordinate-kinds) decides).
    pub kinds: Vec<Option<CoordinateKind>>,
    /// Each coordinate's range `[lo, hi]` as the spec gives it (`range = [0.05, 2.0]`): the
    /// configurations the mechanism can be in, where the derivation checks the mass matrix and
    /// the potential energy (`None`: `[-pi, pi]`).
    pub ranges: Vec<Option<(f64, f64)>>,
    /// Parameters given by value.
    pub parameters: Vec<Parameter>,
    /// Parameters given by expressions, in dependency order.
    pub derived: Vec<Derived>,
    /// Kinetic energy `T(q, q_dot)`.
    pub kinetic: Located,
    /// Potential energy `V(q)`.
    pub potential: Located,
    /// Viscous damping coefficient per coordinate (`None`: undamped).
    pub damping: Vec<Option<Located>>,
    /// Inputs: name and the coordinate whose generalized force each one is.
    pub inputs: Vec<(String, usize)>,
    /// Disturbances: name and coordinate.
    pub disturbances: Vec<(String, usize)>,
    /// The declared outputs `y(q, q_dot, u)`, in file order; the generated code puts the energy
    /// ([`ENERGY_OUTPUT`]) before them.
    pub outputs: Vec<Output>,
}

impl Spec {
    /// The velocity symbol of coordinate `i`.
    pub fn velocity(&self, i: usize) -> String {
        format!("{}_dot", self.coordinates[i])
    }

    /// State names in state order: `q0, q0_dot, q1, q1_dot, ...`.
    pub fn state_names(&self) -> Vec<String> {
        (0..self.coordinates.len())
            .flat_map(|i| [self.coordinates[i].clone(), self.velocity(i)])
            .collect()
    }

    /// Reads a spec file and checks its declarations: see [`Spec::read`].
    pub fn read_file(path: &std::path::Path) -> Result<(Spec, Vec<SpecError>), SpecErrors> {
        let file = path.display().to_string();
        match std::fs::read_to_string(path) {
            Ok(text) => Spec::read(&file, &text),
            Err(e) => Err(SpecErrors(vec![SpecError {
                file,
                line: 0,
                column: 0,
                field: "(file)".into(),
                message: format!("cannot read the spec file: {e}"),
            }])),
        }
    }

    /// Reads a spec's text (`file` names it in messages) and checks its declarations (names,
    /// values, sections). The error is a text that is not a spec at all (TOML syntax, a
    /// missing section, a value of the wrong type); otherwise the spec as far as it could be
    /// read comes with the declaration errors found in it, so that the next stage
    /// (`parse::parse_spec`) can report its expressions' errors together with them.
    /// The expression strings are not looked at here.
    pub fn read(file: &str, text: &str) -> Result<(Spec, Vec<SpecError>), SpecErrors> {
        let source = Source {
            file: file.to_string(),
            text: text.to_string(),
        };
        let raw: RawSpec = match toml::from_str(text) {
            Ok(r) => r,
            Err(e) => {
                let offset = e.span().map_or(0, |s| s.start);
                let (field, message) = describe_toml_error(text, offset, e.message().trim());
                return Err(SpecErrors(vec![source.error(offset, &field, message)]));
            }
        };
        Ok(check(source, raw))
    }
}

/// The field and message of a TOML error at `offset`: the field is the one the message names
/// (`unknown field `foo``, `missing field `energy``), else the key written on the error's
/// line under its table header, else `(syntax)`; serde's type names are replaced by what the
/// spec expects there, and a duplicate key is named.
fn describe_toml_error(text: &str, offset: usize, message: &str) -> (String, String) {
    let named = ["unknown field `", "missing field `", "duplicate field `"]
        .iter()
        .find_map(|p| {
            let rest = &message[message.find(p)? + p.len()..];
            Some(rest[..rest.find('`')?].to_string())
        });
    let at_line = key_at(text, offset);
    let field = match (&named, &at_line) {
        // An unknown field inside an inline table: `parameters.m = { foo = 1 }`.
        (Some(f), Some((table, Some(key)))) if key != f && !message.contains("duplicate") => {
            if table.is_empty() {
                format!("{key}.{f}")
            } else {
                format!("{table}.{key}.{f}")
            }
        }
        (Some(f), Some((table, _))) if !table.is_empty() && !message.contains("duplicate") => {
            format!("{table}.{f}")
        }
        (Some(f), _) => f.clone(),
        (None, Some((table, Some(key)))) if table.is_empty() => key.clone(),
        (None, Some((table, Some(key)))) => format!("{table}.{key}"),
        (None, Some((table, None))) if !table.is_empty() => table.clone(),
        _ => "(syntax)".to_string(),
    };
    let mut message = message
        .replace(
            "expected struct RawParam",
            "expected a table like { value = 0.1, unit = \"kg\" } or { expr = \"m*l^2\" }",
        )
        .replace(
            "expected struct RawEnergy",
            "expected a table with `kinetic` and `potential` (expression strings)",
        )
        .replace("expected struct RawSpec", "expected a spec (a TOML table)");
    if message == "duplicate key" {
        if let Some((_, Some(key))) = &at_line {
            message = format!("duplicate key `{key}`: it is already defined above");
        }
    }
    (field, message)
}

/// The table header in force at `offset` (dotted, `""` at the top) and the key written at the
/// start of its line, if any.
fn key_at(text: &str, offset: usize) -> Option<(String, Option<String>)> {
    let mut table = String::new();
    let mut start = 0;
    for line in text.split_inclusive('\n') {
        let end = start + line.len();
        let trimmed = line.trim();
        if offset < end || end == text.len() {
            if let Some(h) = trimmed.strip_prefix('[') {
                // On a header line: that table.
                let h = h.trim_start_matches('[');
                let name = h.find(']').map_or("", |c| h[..c].trim());
                return Some((name.to_string(), None));
            }
            let key: String = trimmed
                .chars()
                .take_while(|c| c.is_ascii_alphanumeric() || *c == '_' || *c == '-')
                .collect();
            let is_key = !key.is_empty() && trimmed[key.len()..].trim_start().starts_with('=');
            return Some((table, is_key.then_some(key)));
        }
        if let Some(h) = trimmed.strip_prefix('[') {
            let h = h.trim_start_matches('[');
            if let Some(close) = h.find(']') {
                table = h[..close].trim().to_string();
            }
        }
        start = end;
    }
    None
}

/// Why `s` cannot name a symbol of a spec (`None`: it can).
fn identifier_problem(s: &str) -> Option<String> {
    let mut cs = s.chars();
    let syntax = matches!(cs.next(), Some(c) if c.is_ascii_alphabetic() || c == '_')
        && cs.all(|c| c.is_ascii_alphanumeric() || c == '_');
    if !syntax {
        return Some(format!(
            "`{s}` is not an identifier (ASCII letters, digits and `_`, not starting with a digit)"
        ));
    }
    if s == "_" {
        return Some("`_` alone is not a name".into());
    }
    if RUST_KEYWORDS.contains(&s) {
        return Some(format!("`{s}` is a Rust keyword"));
    }
    if EXPRESSION_NAMES.contains(&s) {
        return Some(format!(
            "`{s}` is reserved: it is a function or constant of the expression language"
        ));
    }
    if GENERATED_NAMES.contains(&s) {
        return Some(format!(
            "`{s}` is reserved: the generated code uses this name itself"
        ));
    }
    None
}

/// Rust's strict and reserved keywords (2021 and 2024 editions): never identifiers.
const RUST_KEYWORDS: &[&str] = &[
    "as",
    "break",
    "const",
    "continue",
    "crate",
    "else",
    "enum",
    "extern",
    "false",
    "fn",
    "for",
    "if",
    "impl",
    "in",
    "let",
    "loop",
    "match",
    "mod",
    "move",
    "mut",
    "pub",
    "ref",
    "return",
    "self",
    "Self",
    "static",
    "struct",
    "super",
    "trait",
    "true",
    "type",
    "unsafe",
    "use",
    "where",
    "while",
    "async",
    "await",
    "dyn",
    "abstract",
    "become",
    "box",
    "do",
    "final",
    "macro",
    "override",
    "priv",
    "typeof",
    "unsized",
    "virtual",
    "yield",
    "try",
    "gen",
    "union",
    "macro_rules",
    "raw",
    "safe",
];

/// The expression language's own names.
const EXPRESSION_NAMES: &[&str] = &["sin", "cos", "tan", "exp", "ln", "log", "sqrt", "pi"];

/// Names the emitted code defines or uses next to the spec's symbols: function arguments, items,
/// the math helpers, and the standard names it refers to.
const GENERATED_NAMES: &[&str] = &[
    "x",
    "u",
    "d",
    "q",
    "p",
    "Params",
    "Jacobians",
    "NX",
    "NQ",
    "NU",
    "ND",
    "NP",
    "NOMINAL",
    "MODEL_NAME",
    "STATE_NAMES",
    "ANGLES",
    "INPUT_NAMES",
    "DISTURBANCE_NAMES",
    "PARAMETER_NAMES",
    "dynamics",
    "dynamics_jacobians",
    "mass_matrix",
    "energy",
    "kinetic_energy",
    "potential_energy",
    "to_array",
    "from_array",
    "math",
    "powi",
    "powf",
    "libm",
    "core",
    "std",
    "alloc",
    "f64",
    "f32",
    "i32",
    "usize",
    "bool",
    "str",
    "Some",
    "None",
    "Ok",
    "Err",
    "Option",
    "Result",
    "Default",
    "Clone",
    "Copy",
    "Debug",
    "PartialEq",
    "Model",
    "NY",
    "OutputJacobians",
    "OUTPUT_NAMES",
    "outputs",
    "outputs_jacobians",
    "Outputs",
];

struct Ctxt {
    source: Source,
    errors: Vec<SpecError>,
}

impl Ctxt {
    fn err(&mut self, offset: usize, field: &str, message: impl Into<String>) {
        let e = self.source.error(offset, field, message);
        self.errors.push(e);
    }
}

fn sorted_by_position<K: Ord, V>(
    map: BTreeMap<Spanned<K>, Spanned<V>>,
) -> Vec<(Spanned<K>, Spanned<V>)> {
    let mut v: Vec<_> = map.into_iter().collect();
    v.sort_by_key(|(k, _)| k.span().start);
    v
}

/// Checks the declarations: the spec as far as it could be read, and what is wrong with it.
fn check(source: Source, raw: RawSpec) -> (Spec, Vec<SpecError>) {
    let mut cx = Ctxt {
        source,
        errors: Vec::new(),
    };
    let mut taken: HashMap<String, &'static str> = HashMap::new();

    let name = raw.name.get_ref().clone();
    if let Some(why) = identifier_problem(&name) {
        cx.err(raw.name.span().start, "name", why);
    }

    let mut coordinates = Vec::new();
    if raw.coordinates.get_ref().is_empty() {
        cx.err(
            raw.coordinates.span().start,
            "coordinates",
            "at least one generalized coordinate is needed",
        );
    }
    let mut kinds = Vec::new();
    let mut ranges = Vec::new();
    for c in raw.coordinates.into_inner() {
        let span = c.span();
        let (c, kind, range) = match c.into_inner() {
            RawCoordinate::Name(n) => (Spanned::new(span, n), None, None),
            RawCoordinate::Table {
                name: Some(n),
                kind,
                range,
            } => (n, kind, range),
            RawCoordinate::Table { name: None, .. } => {
                cx.err(
                    span.start,
                    "coordinates",
                    "missing `name` (the coordinate's name, e.g. { name = \"phi\", kind = \"angle\" })",
                );
                continue;
            }
        };
        let n = c.get_ref().clone();
        ranges.push(range.and_then(|r| match r.get_ref().as_slice() {
            &[lo, hi] if lo.is_finite() && hi.is_finite() && lo < hi => Some((lo, hi)),
            _ => {
                cx.err(
                    r.span().start,
                    &format!("coordinates.{n}.range"),
                    "expected two finite numbers [lo, hi] with lo < hi (the configurations the \
                     mechanism can be in, where the mass matrix is checked)",
                );
                None
            }
        }));
        kinds.push(kind.and_then(|k| {
            let known = CoordinateKind::from_name(k.get_ref());
            if known.is_none() {
                cx.err(
                    k.span().start,
                    &format!("coordinates.{n}.kind"),
                    format!(
                        "unknown coordinate kind `{}`: expected `angle` (2*pi-periodic, may be \
                         wrapped) or `linear`",
                        k.get_ref()
                    ),
                );
            }
            known
        }));
        let velocity = format!("{n}_dot");
        if let Some(why) = identifier_problem(&n) {
            cx.err(c.span().start, "coordinates", why);
        } else if let Some(kind) = taken.get(&n) {
            let message = if *kind == "velocity" {
                format!(
                    "`{n}` is already the velocity of coordinate `{}`",
                    &n[..n.len() - 4]
                )
            } else {
                format!("coordinate `{n}` declared twice")
            };
            cx.err(c.span().start, "coordinates", message);
        } else if taken.contains_key(&velocity) {
            cx.err(
                c.span().start,
                "coordinates",
                format!(
                    "the velocity of `{n}` would be `{velocity}`, which is already a coordinate"
                ),
            );
        } else if let Some(why) = identifier_problem(&velocity) {
            cx.err(
                c.span().start,
                "coordinates",
                format!("its velocity: {why}"),
            );
        } else {
            taken.insert(n.clone(), "coordinate");
            taken.insert(velocity, "velocity");
        }
        coordinates.push(n);
    }

    let mut parameters = Vec::new();
    let mut derived = Vec::new();
    for (key, def) in sorted_by_position(raw.parameters) {
        let pname = key.get_ref().clone();
        let field = format!("parameters.{pname}");
        let at = key.span().start;
        if let Some(why) = identifier_problem(&pname) {
            cx.err(at, &field, why);
            continue;
        }
        if let Some(kind) = taken.get(&pname) {
            cx.err(at, &field, format!("`{pname}` is already a {kind}"));
            continue;
        }
        let def_span = def.span();
        let def = def.into_inner();
        let unit = def.unit.unwrap_or_default();
        let doc = def.doc.unwrap_or_default();
        match (def.value, def.expr) {
            (Some(v), None) => {
                let value = *v.get_ref();
                if !value.is_finite() {
                    cx.err(v.span().start, &field, "the value must be finite");
                }
                if matches!(Quantity::of_unit(&unit), Quantity::Mass | Quantity::Inertia)
                    && value <= 0.0
                {
                    let what = if Quantity::of_unit(&unit) == Quantity::Mass {
                        "a mass"
                    } else {
                        "an inertia"
                    };
                    cx.err(
                        v.span().start,
                        &field,
                        format!("{what} must be positive, got {value}"),
                    );
                }
                taken.insert(pname.clone(), "parameter");
                parameters.push(Parameter {
                    name: pname,
                    value,
                    unit,
                    doc,
                    offset: at,
                });
            }
            (None, Some(e)) => {
                taken.insert(pname.clone(), "parameter");
                derived.push(Derived {
                    name: pname,
                    expr: cx.source.locate(e, &field),
                    unit,
                    doc,
                });
            }
            (Some(_), Some(_)) => cx.err(
                def_span.start,
                &field,
                "give either `value` or `expr`, not both",
            ),
            (None, None) => cx.err(
                def_span.start,
                &field,
                "missing `value` (a number) or `expr` (an expression of other parameters)",
            ),
        }
    }

    let locate = |cx: &Ctxt, s: Spanned<String>, field: &str| cx.source.locate(s, field);
    let energy = raw.energy.into_inner();
    let kinetic = locate(&cx, energy.kinetic, "energy.kinetic");
    let potential = locate(&cx, energy.potential, "energy.potential");

    let coord_index = |n: &str| coordinates.iter().position(|c| c == n);
    let mut damping = vec![None; coordinates.len()];
    for (key, val) in sorted_by_position(raw.damping) {
        let field = format!("damping.{}", key.get_ref());
        match coord_index(key.get_ref()) {
            Some(i) => damping[i] = Some(locate(&cx, val, &field)),
            None => cx.err(
                key.span().start,
                &field,
                format!(
                    "`{}` is not a coordinate (coordinates: {})",
                    key.get_ref(),
                    coordinates.join(", ")
                ),
            ),
        }
    }
    let forces = |cx: &mut Ctxt,
                  taken: &mut HashMap<String, &'static str>,
                  map: BTreeMap<Spanned<String>, Spanned<String>>,
                  section: &str,
                  kind: &'static str| {
        let mut out = Vec::new();
        for (key, val) in sorted_by_position(map) {
            let n = key.get_ref().clone();
            let field = format!("{section}.{n}");
            if let Some(why) = identifier_problem(&n) {
                cx.err(key.span().start, &field, why);
                continue;
            }
            if let Some(k) = taken.get(&n) {
                cx.err(key.span().start, &field, format!("`{n}` is already a {k}"));
                continue;
            }
            match coord_index(val.get_ref()) {
                Some(i) => {
                    taken.insert(n.clone(), kind);
                    out.push((n, i));
                }
                None => cx.err(
                    val.span().start,
                    &field,
                    format!(
                        "`{}` is not a coordinate (coordinates: {})",
                        val.get_ref(),
                        coordinates.join(", ")
                    ),
                ),
            }
        }
        out
    };
    let inputs = forces(&mut cx, &mut taken, raw.inputs, "inputs", "input");
    let disturbances = forces(
        &mut cx,
        &mut taken,
        raw.disturbances,
        "disturbances",
        "disturbance",
    );

    let outputs = check_outputs(&mut cx, &taken, raw.outputs);

    let spec = Spec {
        source: cx.source.clone(),
        name,
        doc: raw.doc.unwrap_or_default(),
        coordinates,
        kinds,
        ranges,
        parameters,
        derived,
        kinetic,
        potential,
        damping,
        inputs,
        disturbances,
        outputs,
    };
    (spec, cx.errors)
}

impl Spec {
    /// An error at a located expression (used by later stages, e.g. the mass-matrix check).
    pub fn error_at(&self, loc: &Located, message: impl Into<String>) -> SpecError {
        self.source.error(loc.offset, &loc.field, message)
    }

    /// An error at a byte offset.
    pub fn error_at_offset(
        &self,
        offset: usize,
        field: &str,
        message: impl Into<String>,
    ) -> SpecError {
        self.source.error(offset, field, message)
    }
}

/// The name of the output that is always there: the total energy `T + V`, output 0.
pub const ENERGY_OUTPUT: &str = "energy";

/// A declared output `y_k(q, q_dot, u)`.
#[derive(Clone, Debug, PartialEq)]
pub struct Output {
    /// Its name (an identifier, unique among the spec's names).
    pub name: String,
    /// The expression.
    pub expr: Located,
    /// The unit as written.
    pub unit: String,
    /// Free text.
    pub doc: String,
}

/// An `[outputs]` entry as written: `name = "expression"` or
/// `name = { expr = "expression", unit = "...", doc = "..." }`.
enum RawOutput {
    Text(String),
    Table {
        expr: Option<Spanned<String>>,
        unit: Option<String>,
        doc: Option<String>,
    },
}

impl<'de> Deserialize<'de> for RawOutput {
    fn deserialize<D: serde::Deserializer<'de>>(de: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = RawOutput;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("an expression string or a table { expr, unit, doc }")
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<RawOutput, E> {
                Ok(RawOutput::Text(v.to_string()))
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                mut map: A,
            ) -> Result<RawOutput, A::Error> {
                let (mut expr, mut unit, mut doc) = (None, None, None);
                while let Some(key) = map.next_key::<String>()? {
                    match key.as_str() {
                        "expr" => expr = Some(map.next_value::<Spanned<String>>()?),
                        "unit" => unit = Some(map.next_value::<String>()?),
                        "doc" => doc = Some(map.next_value::<String>()?),
                        other => {
                            return Err(serde::de::Error::unknown_field(
                                other,
                                &["expr", "unit", "doc"],
                            ))
                        }
                    }
                }
                Ok(RawOutput::Table { expr, unit, doc })
            }
        }
        de.deserialize_any(V)
    }
}

/// Checks the `[outputs]` section: names are identifiers not used by anything else (nor
/// `energy`, which is always there), each entry has an expression.
fn check_outputs(
    cx: &mut Ctxt,
    taken: &HashMap<String, &'static str>,
    raw: BTreeMap<Spanned<String>, Spanned<RawOutput>>,
) -> Vec<Output> {
    let mut out = Vec::new();
    for (key, val) in sorted_by_position(raw) {
        let n = key.get_ref().clone();
        let field = format!("outputs.{n}");
        let at = key.span().start;
        if n == ENERGY_OUTPUT {
            cx.err(
                at,
                &field,
                "`energy` (T + V) is always output 0; give this output another name",
            );
            continue;
        }
        if let Some(why) = identifier_problem(&n) {
            cx.err(at, &field, why);
            continue;
        }
        if let Some(k) = taken.get(&n) {
            cx.err(at, &field, format!("`{n}` is already a {k}"));
            continue;
        }
        let span = val.span();
        let (expr, unit, doc) = match val.into_inner() {
            RawOutput::Text(text) => (
                cx.source.locate(Spanned::new(span.clone(), text), &field),
                String::new(),
                String::new(),
            ),
            RawOutput::Table { expr, unit, doc } => match expr {
                Some(e) => (
                    cx.source.locate(e, &field),
                    unit.unwrap_or_default(),
                    doc.unwrap_or_default(),
                ),
                None => {
                    cx.err(
                        span.start,
                        &field,
                        "missing `expr` (an expression of the parameters, coordinates, velocities and inputs)",
                    );
                    continue;
                }
            },
        };
        out.push(Output {
            name: n,
            expr,
            unit,
            doc,
        });
    }
    out
}
