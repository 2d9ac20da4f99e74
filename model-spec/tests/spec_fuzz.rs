//! End-to-end fuzzing of the spec entry point (`compile_str`, what `furuta codegen` and
//! `furuta eval --spec` call) over mutated copies of the shipped specs: a bounded, seeded run
//! in which no mutant may panic, every refused mutant's errors must each name a line and a
//! column inside the file (and its field), and every accepted mutant must emit code.
//!
//! The mutations are the mistakes people make and the ones that broke the engine before:
//! deleted, duplicated and swapped lines, stray characters (quotes, backslashes, brackets,
//! non-ASCII letters and spaces), escapes followed by multi-byte characters, deep nesting,
//! renamed keys, and numbers that overflow or vanish.

use model_spec::{compile_str, standalone_file, EmitOptions, MathBackend, BUILTIN_SPECS};

/// SplitMix64: a tiny seeded generator, so the run is the same every time.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
    fn pick<T: Copy>(&mut self, v: &[T]) -> T {
        v[self.below(v.len())]
    }
}

/// Byte offsets of the character boundaries of `s` (0 and `s.len()` included).
fn boundaries(s: &str) -> Vec<usize> {
    s.char_indices()
        .map(|(i, _)| i)
        .chain(std::iter::once(s.len()))
        .collect()
}

const SNIPPETS: &[&str] = &[
    "(",
    ")",
    "^",
    "**",
    "*",
    "/",
    "-",
    "+",
    "\"",
    "'",
    "\\",
    "\\t",
    "\\\"é",
    "\\u00e9",
    "\\u",
    "é",
    "\u{a0}",
    "\u{3000}",
    "[",
    "]",
    "{",
    "}",
    "=",
    ",",
    "#",
    "\n",
    "\r\n",
    ".",
    "e",
    "1e308",
    "1e-320",
    "0",
    "-0.0",
    "nan",
    "inf",
    "_",
    "theta1_dot",
    "theta0",
    "sin(",
    "sqrt(",
    "ln(",
    "x",
    "u",
    "break",
    "Some",
    "NP",
    "m2",
    "L1",
    "pi",
    "\"\"\"",
    "'''",
    "dot",
];

const KEYS: &[&str] = &[
    "name",
    "doc",
    "coordinates",
    "parameters",
    "energy",
    "kinetic",
    "potential",
    "damping",
    "inputs",
    "disturbances",
    "value",
    "expr",
    "unit",
];

fn mutate(rng: &mut Rng, text: &str) -> String {
    let mut s = text.to_string();
    for _ in 0..1 + rng.below(3) {
        let b = boundaries(&s);
        match rng.below(10) {
            // Insert a snippet.
            0..=2 => {
                let at = rng.pick(&b);
                s.insert_str(at, rng.pick(SNIPPETS));
            }
            // Delete a short range.
            3 | 4 => {
                let i = rng.below(b.len());
                let j = (i + 1 + rng.below(8)).min(b.len() - 1);
                s.replace_range(b[i]..b[j], "");
            }
            // Delete, duplicate or swap whole lines.
            5 => {
                let mut lines: Vec<&str> = s.lines().collect();
                if lines.len() > 1 {
                    let i = rng.below(lines.len());
                    match rng.below(3) {
                        0 => {
                            lines.remove(i);
                        }
                        1 => lines.insert(i, lines[i]),
                        _ => {
                            let j = rng.below(lines.len());
                            lines.swap(i, j);
                        }
                    }
                }
                s = lines.join("\n");
            }
            // Rename a key.
            6 => {
                let from = rng.pick(KEYS);
                let to = rng.pick(KEYS);
                s = s.replacen(from, to, 1);
            }
            // Deep nesting somewhere.
            7 => {
                let at = rng.pick(&b);
                let depth = [50, 199, 201, 1000, 30_000][rng.below(5)];
                let what = ["(", "-", "sin(", "x^"][rng.below(4)];
                s.insert_str(at, &what.repeat(depth));
            }
            // Change a number.
            8 => {
                let digits: Vec<usize> = s
                    .char_indices()
                    .filter(|(_, c)| c.is_ascii_digit())
                    .map(|(i, _)| i)
                    .collect();
                if !digits.is_empty() {
                    let i = rng.pick(&digits);
                    let with = rng.pick(&["e400", "e-400", "0", "9999999", ".", "-"]);
                    s.replace_range(i..i + 1, with);
                }
            }
            // Replace one character by a snippet.
            _ => {
                if b.len() > 1 {
                    let i = rng.below(b.len() - 1);
                    s.replace_range(b[i]..b[i + 1], rng.pick(SNIPPETS));
                }
            }
        }
    }
    s
}

/// One mutant: no panic; errors placed inside the file; accepted specs emit code.
fn check(case: usize, text: &str) -> Result<bool, String> {
    let lines = text.split('\n').count();
    let outcome = std::panic::catch_unwind(|| match compile_str("fuzz.toml", text) {
        Ok(model) => {
            let opts = EmitOptions {
                math: MathBackend::Std,
                spec_label: "fuzz.toml".into(),
            };
            let code = standalone_file(&model, &opts, false);
            Ok(code.contains("pub fn dynamics"))
        }
        Err(errors) => Err(errors),
    });
    match outcome {
        Err(_) => Err(format!("case {case}: panicked on\n{text}")),
        Ok(Ok(true)) => Ok(true),
        Ok(Ok(false)) => Err(format!("case {case}: accepted but no dynamics emitted")),
        Ok(Err(errors)) => {
            if errors.0.is_empty() {
                return Err(format!("case {case}: refused with no error"));
            }
            for e in &errors.0 {
                let text_line = text.split('\n').nth(e.line.saturating_sub(1));
                let fits = e.line >= 1
                    && e.line <= lines
                    && e.column >= 1
                    && text_line.is_some_and(|l| e.column <= l.chars().count() + 1);
                if !fits || e.message.is_empty() || e.field.is_empty() {
                    return Err(format!(
                        "case {case}: error outside the file or without field/message: {e}\n{text}"
                    ));
                }
                if e.message.contains("Raw") {
                    return Err(format!("case {case}: internal type name leaked: {e}"));
                }
            }
            Ok(false)
        }
    }
}

#[test]
fn mutated_specs_never_panic_and_every_error_names_line_and_column() {
    // The binary runs the engine on its main thread (8 MiB of stack): so does this test.
    let handle = std::thread::Builder::new()
        .stack_size(8 << 20)
        .spawn(|| {
            let started = std::time::Instant::now();
            let mut rng = Rng(0x5EED_F0220);
            let (mut accepted, mut refused) = (0usize, 0usize);
            let mut failures = Vec::new();
            let cases = 6000;
            for case in 0..cases {
                let (_, base) = BUILTIN_SPECS[case % BUILTIN_SPECS.len()];
                let text = mutate(&mut rng, base);
                match check(case, &text) {
                    Ok(true) => accepted += 1,
                    Ok(false) => refused += 1,
                    Err(msg) => failures.push(msg),
                }
                // Bounded in time as well as in count.
                if started.elapsed().as_secs() > 30 {
                    break;
                }
            }
            (accepted, refused, failures, started.elapsed())
        })
        .unwrap();
    // Panics inside are caught per case; quiet their default message.
    let (accepted, refused, failures, took) = handle.join().unwrap();
    assert!(
        failures.is_empty(),
        "{} of {} mutants failed; first:\n{}",
        failures.len(),
        accepted + refused + failures.len(),
        failures[0]
    );
    // The mutations must exercise both sides: some mutants still compile, most do not.
    assert!(accepted >= 200, "only {accepted} mutants compiled");
    assert!(refused >= 2000, "only {refused} mutants were refused");
    eprintln!("{accepted} accepted, {refused} refused in {took:?}");
}
