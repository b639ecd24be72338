//! The motion script: a small, line-oriented text form of a [`Program`] that people can read,
//! write and diff, and that [`parse`] turns back into exactly the [`Program`] that [`write()`]
//! was given (`parse(&write(p)) == Ok(p)` for every valid program).
//!
//! # Example
//!
//! ```text
//! waam-motion 1
//! program BLADE_L000
//! group r1 robot dof 6 tool 12 pulses_per_deg 1341.38 1907.67 1200 1000 1000 500 vmax 3.4 3.3 3.7 6.1 6.1 8.7
//! group s1 station dof 2 pulses_per_deg 1994.296925 1376.711214 vmax 1.4 2.8
//!
//! # approach: both groups at 10 % of their joint speed, stop exactly
//! moveJ r1 joints(0.1, -0.2, 0.3, 0, 0.5, 0) 10% + s1 joints(0, 1.5) 10%
//! arcOn job 215
//! moveL r1 pose(1000, 0, 500; 0, 0.7071067811865476, 0, 0.7071067811865476) 8mm/s + moveJ s1 joints(0, 1.25) 12.5% blend 3
//! arcSet feed 110ipm
//! moveC r1 via joints(0.1, -0.1, 0.3, 0, 0.5, 0) to joints(0.2, -0.1, 0.3, 0, 0.5, 0) 8.5mm/s
//! arcOff
//! comment "layer 0 \"done\""
//! output 12 on
//! waitInput 3 on timeout 2.5s
//! wait 0.5s
//! pulse 12 0.3s
//! startTask 1 TURN
//!   moveJ s1 joints(0, 3.1) 20%
//! endTask
//! waitTask 1
//! ```
//!
//! # Lines and tokens
//!
//! - The text is UTF-8 (a leading byte-order mark is skipped), read line by line (`\n` or
//!   `\r\n`). Blank lines are ignored, and `#` outside a quoted string starts a comment that
//!   runs to the end of the line (such comments are dropped; the `comment` instruction holds
//!   the comments that belong to the program). Only blank and `#` lines may precede the header.
//! - Tokens are separated by whitespace. `(`, `)`, `,` and `;` are tokens of their own and need
//!   no spaces around them; so is a `+` that is not the sign of a number (`+s1` is `+` `s1`).
//! - Keywords are case-sensitive. Numbers are decimal, optionally signed, with an optional
//!   fraction and exponent (`0`, `-0.25`, `1e-7`, `3.5E+12`); they must be finite (no `NaN`,
//!   no `inf`, nothing that overflows). Integers are plain digits.
//! - Strings are in double quotes and may hold any character but a line break; `\"` and `\\`
//!   are the only escapes.
//! - Error positions ([`ScriptError`]) are 1-based; columns count characters (a tab is one) and
//!   point at the offending token, or just past the last token when a line ends too early.
//!
//! # Grammar
//!
//! ```text
//! script      = header program-line { group-line } { instruction }
//! header      = "waam-motion" "1"
//! program-line= "program" ( word | string )                     non-empty
//! group-line  = "group" NAME ( "robot" | "station" ) "dof" INT [ "tool" INT ]
//!               "pulses_per_deg" NUM{dof} "vmax" NUM{dof}
//! instruction = move | "arcOn" weld | "arcSet" weld | "arcOff" | "comment" string
//!             | "wait" SECONDS | "output" IO ( "on" | "off" ) | "pulse" IO SECONDS
//!             | "waitInput" IO ( "on" | "off" ) [ "timeout" SECONDS ]
//!             | "startTask" INT ( word | string ) { instruction } "endTask"
//!             | "waitTask" INT
//! move        = MOVE part { "+" [ MOVE ] part } [ "blend" INT ]
//! MOVE        = "moveJ" | "moveL" | "moveC"
//! part        = NAME target SPEED                                 for moveJ, moveL
//!             | NAME "via" target "to" target SPEED               for moveC
//! target      = "joints" "(" [ NUM { "," NUM } ] ")"
//!             | "pose" "(" NUM "," NUM "," NUM ";" NUM "," NUM "," NUM "," NUM ")"
//!               [ "rconf" "(" FLAG "," FLAG "," FLAG "," FLAG "," FLAG "," FLAG ")" ]
//! SPEED       = NUM "mm/s" | NUM "%"                               no space before the unit
//! weld        = "job" INT | "feed" NUM "ipm"                       no space before the unit
//! SECONDS     = NUM "s"                                            no space before the unit
//! IO          = INT                                                1..=2048
//! NAME        = [A-Za-z_][A-Za-z0-9_]*                             not a MOVE keyword
//! word        = one or more characters other than whitespace and ( ) , ; " #
//! string      = '"' { any character but \ and " | '\"' | '\\' } '"'
//! INT         = [0-9]+          NUM = a finite decimal number (see above)
//! FLAG        = "0" | "1"       the manipulator type's flags l, m, n, o, p, q (ArmConfig)
//! ```
//!
//! # Meaning and rules
//!
//! - One header line, then one `program` line, then the `group` lines (in [`Program::groups`]
//!   order), then the instructions. Group names are ASCII identifiers (`[A-Za-z_][A-Za-z0-9_]*`),
//!   unique, and not `moveJ`, `moveL` or `moveC`.
//! - A group has `dof` >= 1 joints; `pulses_per_deg` (encoder pulses per joint degree) and `vmax`
//!   (joint speed limits, rad/s) each take exactly `dof` numbers above 0. `tool` (0..=255, the
//!   controller tool file) is for robots only and optional.
//! - A move is one [`Instruction::Move`]: every `+`-separated part is one [`GroupMove`], in order
//!   (the first is the master). A part after `+` without its own `moveJ`/`moveL`/`moveC` moves
//!   like the first part. Each group takes part at most once, and a move has at least one part.
//! - `joints(...)` holds joint values in **radians**, exactly one per joint of the group.
//!   `pose(x, y, z; w, qx, qy, qz)` is a TCP pose in the robot's base frame: translation in mm
//!   and a unit quaternion (norm within 1e-6 of 1). Stations only take joint targets.
//! - `moveC` is for robots only; it goes from the current point through `via` to the target,
//!   and `via` and target are both joints or both poses.
//! - `mm/s` is a TCP speed above 0; `%` is a joint speed above 0 and at most 100, in percent of
//!   each joint's `vmax`. Any interpolation may take either.
//! - `blend` is the blending level 0 (stop exactly) to 8; without it the level is 0.
//! - `arcOn`/`arcSet` take a weld-source job number (0..=4294967295) or a wire-feed rate in
//!   inches per minute above 0.
//! - `wait` stands still for a time of at least 0 s; `output` switches a general-purpose
//!   output; `pulse` turns one on for a time above 0 s and goes on at once; `waitInput` waits
//!   for a general-purpose input to be on (or off), at most `timeout` (at least 0 s) when given.
//!   I/O numbers run from 1 to [`MAX_IO`].
//! - `startTask n NAME` … `endTask` is a program of its own (the same groups), started on
//!   parallel task `n` (1..=255) while the program goes on; `waitTask n` waits until it has
//!   ended. The block's lines start and end on lines of their own.
//!
//! # Canonical form
//!
//! [`write()`] puts single spaces between tokens, writes `+ NAME` (adding the part's own move
//! keyword only when it differs from the first part's), leaves out `blend 0`, quotes the program
//! name unless it is made of ASCII letters, digits, `_`, `-` and `.`, and writes numbers in the
//! shortest form that reads back to the same `f64` (exponent form below 1e-5 and from 1e16 on).

use super::model::{
    ArmConfig, Group, GroupKind, GroupMove, Instruction, MAX_IO, MoveKind, Program, Speed, Target,
    WeldSetting,
};

/// The first line of every script: the format name and [`VERSION`].
pub const HEADER: &str = "waam-motion 1";
/// The version of the format this module reads and writes.
pub const VERSION: u64 = 1;
/// The highest blending level.
pub const MAX_BLEND: u8 = 8;
/// How far the norm of a pose's quaternion may be from 1.
pub const QUATERNION_TOLERANCE: f64 = 1e-6;

const MOVE_KEYWORDS: [&str; 3] = ["moveJ", "moveL", "moveC"];

/// Why a script does not parse, and where.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("line {line}, column {column}: {message}")]
pub struct ScriptError {
    /// 1-based line number.
    pub line: usize,
    /// 1-based column (in characters) of the offending token, or just past the line's last
    /// token when the line ends too early.
    pub column: usize,
    /// What was expected and what was found.
    pub message: String,
}

// ------------------------------------------------------------------------------------------
// Writer

/// The canonical script of `program` (see the module docs). A valid program's script parses
/// back to an equal program; an invalid one (say, a NaN joint) gives a script [`parse`] rejects.
pub fn write(program: &Program) -> String {
    let mut out = String::new();
    out.push_str(HEADER);
    out.push_str("\nprogram ");
    if is_bare_name(&program.name) {
        out.push_str(&program.name);
    } else {
        push_quoted(&mut out, &program.name);
    }
    out.push('\n');
    for group in &program.groups {
        push_group(&mut out, group);
    }
    push_instructions(&mut out, &program.groups, &program.instructions, 0);
    out
}

/// The instructions one per line, indented by `depth` levels (a parallel task's block).
fn push_instructions(
    out: &mut String,
    groups: &[Group],
    instructions: &[Instruction],
    depth: usize,
) {
    for instruction in instructions {
        out.push_str(&"  ".repeat(depth));
        if let Instruction::StartTask { task, program } = instruction {
            out.push_str(&format!("startTask {task} "));
            if is_bare_name(&program.name) {
                out.push_str(&program.name);
            } else {
                push_quoted(out, &program.name);
            }
            out.push('\n');
            push_instructions(out, groups, &program.instructions, depth + 1);
            out.push_str(&"  ".repeat(depth));
            out.push_str("endTask\n");
            continue;
        }
        push_instruction(out, groups, instruction);
        out.push('\n');
    }
}

fn push_group(out: &mut String, group: &Group) {
    out.push_str("group ");
    out.push_str(&group.name);
    out.push_str(match group.kind {
        GroupKind::Robot => " robot dof ",
        GroupKind::Station => " station dof ",
    });
    out.push_str(&group.dof.to_string());
    if let Some(tool) = group.tool_number {
        out.push_str(" tool ");
        out.push_str(&tool.to_string());
    }
    out.push_str(" pulses_per_deg");
    for value in &group.pulses_per_deg {
        out.push(' ');
        out.push_str(&number_text(*value));
    }
    out.push_str(" vmax");
    for value in &group.velocity_limits_rad_per_s {
        out.push(' ');
        out.push_str(&number_text(*value));
    }
    out.push('\n');
}

fn push_instruction(out: &mut String, groups: &[Group], instruction: &Instruction) {
    match instruction {
        Instruction::Move { moves, blend } => {
            let master = moves.first().map_or("moveJ", |m| move_keyword(&m.kind));
            out.push_str(master);
            for (i, part) in moves.iter().enumerate() {
                let keyword = move_keyword(&part.kind);
                if i > 0 {
                    out.push_str(" +");
                    if keyword != master {
                        out.push(' ');
                        out.push_str(keyword);
                    }
                }
                out.push(' ');
                // An out-of-range index has no name; "?" makes the script fail to parse.
                out.push_str(groups.get(part.group).map_or("?", |g| g.name.as_str()));
                if let MoveKind::C { via } = &part.kind {
                    out.push_str(" via ");
                    push_target(out, via);
                    out.push_str(" to");
                }
                out.push(' ');
                push_target(out, &part.target);
                out.push(' ');
                match part.speed {
                    Speed::Linear { mm_per_s } => {
                        out.push_str(&number_text(mm_per_s));
                        out.push_str("mm/s");
                    }
                    Speed::Joint { percent } => {
                        out.push_str(&number_text(percent));
                        out.push('%');
                    }
                    Speed::Relative { mm_per_s, base_mm_per_s } => {
                        out.push_str("relative ");
                        out.push_str(&number_text(mm_per_s));
                        out.push_str("mm/s base ");
                        out.push_str(&number_text(base_mm_per_s));
                        out.push_str("mm/s");
                    }
                }
            }
            if *blend != 0 {
                out.push_str(" blend ");
                out.push_str(&blend.to_string());
            }
        }
        Instruction::ArcOn(setting) => push_weld(out, "arcOn", *setting),
        Instruction::ArcSet(setting) => push_weld(out, "arcSet", *setting),
        Instruction::ArcOff => out.push_str("arcOff"),
        Instruction::Comment(text) => {
            out.push_str("comment ");
            push_quoted(out, text);
        }
        Instruction::Wait { seconds } => {
            out.push_str("wait ");
            push_seconds(out, *seconds);
        }
        Instruction::SetOutput { output, on } => {
            out.push_str(&format!("output {output} {}", on_off(*on)));
        }
        Instruction::Pulse { output, seconds } => {
            out.push_str(&format!("pulse {output} "));
            push_seconds(out, *seconds);
        }
        // Written as a block by `push_instructions`.
        Instruction::StartTask { .. } => {}
        Instruction::WaitTask { task } => out.push_str(&format!("waitTask {task}")),
        Instruction::WaitInput { input, on, timeout_s } => {
            out.push_str(&format!("waitInput {input} {}", on_off(*on)));
            if let Some(t) = timeout_s {
                out.push_str(" timeout ");
                push_seconds(out, *t);
            }
        }
    }
}

fn on_off(on: bool) -> &'static str {
    if on { "on" } else { "off" }
}

fn push_seconds(out: &mut String, seconds: f64) {
    out.push_str(&number_text(seconds));
    out.push('s');
}

fn push_target(out: &mut String, target: &Target) {
    let list =
        |values: &[f64]| values.iter().map(|v| number_text(*v)).collect::<Vec<_>>().join(", ");
    match target {
        Target::Joints(values) => {
            out.push_str("joints(");
            out.push_str(&list(values));
        }
        Target::Pose { translation_mm, rotation_wxyz, config } => {
            out.push_str("pose(");
            out.push_str(&list(translation_mm));
            out.push_str("; ");
            out.push_str(&list(rotation_wxyz));
            out.push(')');
            if let Some(c) = config {
                let flags: Vec<String> = c.rconf().iter().map(i32::to_string).collect();
                out.push_str(" rconf(");
                out.push_str(&flags.join(", "));
                out.push(')');
            }
            return;
        }
    }
    out.push(')');
}

fn push_weld(out: &mut String, keyword: &str, setting: WeldSetting) {
    out.push_str(keyword);
    match setting {
        WeldSetting::Job(job) => {
            out.push_str(" job ");
            out.push_str(&job.to_string());
        }
        WeldSetting::FeedIpm(ipm) => {
            out.push_str(" feed ");
            out.push_str(&number_text(ipm));
            out.push_str("ipm");
        }
    }
}

fn push_quoted(out: &mut String, text: &str) {
    out.push('"');
    for c in text.chars() {
        if matches!(c, '"' | '\\') {
            out.push('\\');
        }
        out.push(c);
    }
    out.push('"');
}

/// The shortest text that reads back to `value`: plain decimal for ordinary magnitudes,
/// exponent form for tiny and huge ones (Rust's `{}` would spell 1e300 with 301 digits).
fn number_text(value: f64) -> String {
    let magnitude = value.abs();
    if magnitude == 0.0 || (1e-5..1e16).contains(&magnitude) || !magnitude.is_finite() {
        format!("{value}")
    } else {
        format!("{value:e}")
    }
}

fn is_bare_name(name: &str) -> bool {
    !name.is_empty()
        && name.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
}

fn is_identifier(name: &str) -> bool {
    let mut chars = name.chars();
    chars.next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

fn move_keyword(kind: &MoveKind) -> &'static str {
    match kind {
        MoveKind::J => "moveJ",
        MoveKind::L => "moveL",
        MoveKind::C { .. } => "moveC",
    }
}

// ------------------------------------------------------------------------------------------
// Lexer

#[derive(Debug, Clone, PartialEq)]
enum Tok<'a> {
    Word(&'a str),
    Str(String),
    /// One of `( ) , ; +`.
    Punct(char),
}

#[derive(Debug, Clone)]
struct Token<'a> {
    tok: Tok<'a>,
    /// 1-based column of the first character.
    column: usize,
    /// Column just past the last character.
    end: usize,
}

fn is_word_char(c: char) -> bool {
    !c.is_whitespace() && !matches!(c, '(' | ')' | ',' | ';' | '"' | '#')
}

fn lex(text: &str, line: usize) -> Result<Vec<Token<'_>>, ScriptError> {
    let chars: Vec<(usize, char)> = text.char_indices().collect();
    let mut tokens = Vec::new();
    let mut i = 0;
    while let Some(&(start, c)) = chars.get(i) {
        let next = chars.get(i + 1).map(|&(_, n)| n);
        let (tok, len) = match c {
            '#' => break,
            c if c.is_whitespace() => {
                i += 1;
                continue;
            }
            '(' | ')' | ',' | ';' => (Tok::Punct(c), 1),
            '+' if !next.is_some_and(|n| n.is_ascii_digit() || n == '.') => (Tok::Punct('+'), 1),
            '"' => {
                let (value, len) = lex_string(&chars, i).map_err(|(index, message)| {
                    ScriptError { line, column: index + 1, message: message.to_string() }
                })?;
                (Tok::Str(value), len)
            }
            _ => {
                let len = chars[i..].iter().take_while(|&&(_, c)| is_word_char(c)).count();
                let stop = chars.get(i + len).map_or(text.len(), |&(b, _)| b);
                (Tok::Word(&text[start..stop]), len)
            }
        };
        tokens.push(Token { tok, column: i + 1, end: i + len + 1 });
        i += len;
    }
    Ok(tokens)
}

/// The string whose opening quote is `chars[open]` and its length in characters, quotes
/// included; or the index of the offending character and what is wrong.
fn lex_string(
    chars: &[(usize, char)],
    open: usize,
) -> Result<(String, usize), (usize, &'static str)> {
    let mut value = String::new();
    let mut j = open + 1;
    loop {
        match chars.get(j).map(|&(_, c)| c) {
            None => return Err((open, "expected a closing \" for this string, found end of line")),
            Some('"') => return Ok((value, j + 1 - open)),
            Some('\\') => match chars.get(j + 1).map(|&(_, c)| c) {
                Some(e @ ('"' | '\\')) => {
                    value.push(e);
                    j += 2;
                }
                _ => return Err((j, "expected an escape \\\" or \\\\ after \\ in a string")),
            },
            Some('\r') => {
                return Err((j, "expected a closing \" for this string, found a line break"));
            }
            Some(c) => {
                value.push(c);
                j += 1;
            }
        }
    }
}

/// A decimal number (sign, digits, fraction, exponent): no `inf`, `NaN` or hex. May be infinite
/// when it overflows; callers check.
fn decimal(text: &str) -> Option<f64> {
    let plausible = text.bytes().any(|b| b.is_ascii_digit())
        && text
            .bytes()
            .all(|b| b.is_ascii_digit() || matches!(b, b'+' | b'-' | b'.' | b'e' | b'E'));
    if plausible { text.parse().ok() } else { None }
}

// ------------------------------------------------------------------------------------------
// Parser

/// The tokens of one line and a cursor into them.
struct Line<'a> {
    number: usize,
    tokens: Vec<Token<'a>>,
    pos: usize,
}

impl<'a> Line<'a> {
    fn peek(&self) -> Option<&Tok<'a>> {
        self.tokens.get(self.pos).map(|t| &t.tok)
    }

    fn peek_word(&self) -> Option<&'a str> {
        match self.peek() {
            Some(Tok::Word(w)) => Some(w),
            _ => None,
        }
    }

    fn bump(&mut self) {
        self.pos += 1;
    }

    fn column(&self) -> usize {
        match self.tokens.get(self.pos) {
            Some(token) => token.column,
            None => self.tokens.last().map_or(1, |t| t.end),
        }
    }

    fn found(&self) -> String {
        match self.peek() {
            None => "end of line".to_string(),
            Some(Tok::Word(w)) => format!("\"{w}\""),
            Some(Tok::Str(s)) => format!("the string {s:?}"),
            Some(Tok::Punct(c)) => format!("\"{c}\""),
        }
    }

    fn error_at(&self, column: usize, message: String) -> ScriptError {
        ScriptError { line: self.number, column, message }
    }

    /// "expected {expected}, found {the current token}", at the current token.
    fn error(&self, expected: &str) -> ScriptError {
        self.error_at(self.column(), format!("expected {expected}, found {}", self.found()))
    }

    fn eat_word(&mut self, word: &str) -> bool {
        let hit = self.peek_word() == Some(word);
        if hit {
            self.bump();
        }
        hit
    }

    fn expect_word(&mut self, word: &str, expected: &str) -> Result<(), ScriptError> {
        if self.eat_word(word) { Ok(()) } else { Err(self.error(expected)) }
    }

    fn eat_punct(&mut self, punct: char) -> bool {
        let hit = self.peek() == Some(&Tok::Punct(punct));
        if hit {
            self.bump();
        }
        hit
    }

    fn expect_punct(&mut self, punct: char, expected: &str) -> Result<(), ScriptError> {
        if self.eat_punct(punct) { Ok(()) } else { Err(self.error(expected)) }
    }

    /// A finite number.
    fn number(&mut self) -> Result<f64, ScriptError> {
        match self.peek_word().and_then(decimal) {
            Some(v) if v.is_finite() => {
                self.bump();
                Ok(v)
            }
            _ => Err(self.error("a finite number")),
        }
    }

    /// A finite number above 0.
    fn positive(&mut self, expected: &str) -> Result<f64, ScriptError> {
        match self.peek_word().and_then(decimal) {
            Some(v) if v.is_finite() && v > 0.0 => {
                self.bump();
                Ok(v)
            }
            _ => Err(self.error(expected)),
        }
    }

    /// A plain-digits integer of at least `min` that fits a `T`.
    fn integer<T: TryFrom<u64>>(&mut self, expected: &str, min: u64) -> Result<T, ScriptError> {
        let value = self
            .peek_word()
            .filter(|w| w.bytes().all(|b| b.is_ascii_digit()))
            .and_then(|w| w.parse::<u64>().ok())
            .filter(|v| *v >= min)
            .and_then(|v| T::try_from(v).ok());
        match value {
            Some(v) => {
                self.bump();
                Ok(v)
            }
            None => Err(self.error(expected)),
        }
    }

    fn finish(&self, expected: &str) -> Result<(), ScriptError> {
        if self.peek().is_none() { Ok(()) } else { Err(self.error(expected)) }
    }
}

/// Parses a motion script (see the module docs) into a validated [`Program`].
pub fn parse(text: &str) -> Result<Program, ScriptError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut name: Option<String> = None;
    let mut header = false;
    let mut groups: Vec<Group> = Vec::new();
    let mut instructions = Vec::new();
    // Open `startTask` blocks: task, name, line, and the instructions around the block.
    let mut tasks: Vec<(u8, String, usize, Vec<Instruction>)> = Vec::new();
    let mut line_count = 0;
    for (index, raw) in text.lines().enumerate() {
        line_count = index + 1;
        let tokens = lex(raw, index + 1)?;
        if tokens.is_empty() {
            continue;
        }
        let mut line = Line { number: index + 1, tokens, pos: 0 };
        if !header {
            line.expect_word("waam-motion", &format!("the header \"{HEADER}\""))?;
            let column = line.column();
            let version: u64 = line.integer(&format!("format version {VERSION}"), 0)?;
            if version != VERSION {
                let message = format!("expected format version {VERSION}, found \"{version}\"");
                return Err(line.error_at(column, message));
            }
            line.finish("end of line")?;
            header = true;
        } else if name.is_none() {
            name = Some(parse_program_line(&mut line)?);
        } else if line.peek_word() == Some("group") && instructions.is_empty() && tasks.is_empty() {
            groups.push(parse_group(&mut line, &groups)?);
        } else if line.eat_word("startTask") {
            let task: u8 = line.integer("a task number 1..=255", 1)?;
            let name = match line.peek() {
                Some(Tok::Word(w)) => (*w).to_string(),
                Some(Tok::Str(s)) if !s.is_empty() => s.clone(),
                _ => return Err(line.error("the task's program name")),
            };
            line.bump();
            line.finish("end of line after the task's program name")?;
            tasks.push((task, name, index + 1, std::mem::take(&mut instructions)));
        } else if line.eat_word("endTask") {
            line.finish("end of line")?;
            let Some((task, name, _, outer)) = tasks.pop() else {
                return Err(line.error_at(
                    1,
                    "expected an instruction, found \"endTask\" without a startTask".to_string(),
                ));
            };
            let program = Program {
                name,
                groups: groups.clone(),
                instructions: std::mem::replace(&mut instructions, outer),
            };
            instructions.push(Instruction::StartTask { task, program: Box::new(program) });
        } else {
            instructions.push(parse_instruction(&mut line, &groups)?);
        }
    }
    if let Some((_, name, opened, _)) = tasks.last() {
        return Err(ScriptError {
            line: opened.to_owned(),
            column: 1,
            message: format!("startTask {name} has no endTask"),
        });
    }
    let end = |expected: &str| ScriptError {
        line: line_count + 1,
        column: 1,
        message: format!("expected {expected}, found end of input"),
    };
    if !header {
        return Err(end(&format!("the header \"{HEADER}\"")));
    }
    let name = name.ok_or_else(|| end("the program line \"program NAME\""))?;
    Ok(Program { name, groups, instructions })
}

fn parse_program_line(line: &mut Line<'_>) -> Result<String, ScriptError> {
    line.expect_word("program", "the program line \"program NAME\"")?;
    let column = line.column();
    let name = match line.peek() {
        Some(Tok::Word(w)) => (*w).to_string(),
        Some(Tok::Str(s)) => s.clone(),
        _ => return Err(line.error("a program name")),
    };
    if name.is_empty() {
        return Err(
            line.error_at(column, "expected a non-empty program name, found \"\"".to_string())
        );
    }
    line.bump();
    line.finish("end of line after the program name (quote a name with spaces)")?;
    Ok(name)
}

fn parse_group(line: &mut Line<'_>, groups: &[Group]) -> Result<Group, ScriptError> {
    line.expect_word("group", "\"group\"")?;
    let column = line.column();
    let name = match line.peek_word() {
        Some(w) if is_identifier(w) && !MOVE_KEYWORDS.contains(&w) => w,
        _ => return Err(line.error("a group name (letters, digits and _, not a move keyword)")),
    };
    if groups.iter().any(|g| g.name == name) {
        return Err(line.error_at(
            column,
            format!("expected a new group name, found \"{name}\" a second time"),
        ));
    }
    line.bump();
    let kind = match line.peek_word() {
        Some("robot") => GroupKind::Robot,
        Some("station") => GroupKind::Station,
        _ => return Err(line.error("\"robot\" or \"station\"")),
    };
    line.bump();
    line.expect_word("dof", "\"dof\"")?;
    let dof: usize = line.integer("a joint count of at least 1", 1)?;
    let tool_number = match kind {
        GroupKind::Robot if line.eat_word("tool") => {
            Some(line.integer("a tool number 0..=255", 0)?)
        }
        _ => None,
    };
    let expected = match (kind, tool_number) {
        (GroupKind::Robot, None) => "\"tool\" or \"pulses_per_deg\"",
        _ => "\"pulses_per_deg\" (stations have no tool)",
    };
    line.expect_word("pulses_per_deg", expected)?;
    let mut pulses_per_deg = Vec::new();
    for i in 1..=dof {
        pulses_per_deg
            .push(line.positive(&format!("pulses_per_deg value {i} of {dof} (a number above 0)"))?);
    }
    line.expect_word("vmax", &format!("\"vmax\" after {dof} pulses_per_deg values"))?;
    let mut velocity_limits_rad_per_s = Vec::new();
    for i in 1..=dof {
        velocity_limits_rad_per_s
            .push(line.positive(&format!("vmax value {i} of {dof} (rad/s above 0)"))?);
    }
    line.finish(&format!("end of line after {dof} vmax values"))?;
    Ok(Group {
        name: name.to_string(),
        kind,
        dof,
        tool_number,
        pulses_per_deg,
        velocity_limits_rad_per_s,
    })
}

fn parse_instruction(line: &mut Line<'_>, groups: &[Group]) -> Result<Instruction, ScriptError> {
    let instruction = match line.peek_word() {
        Some(w) if MOVE_KEYWORDS.contains(&w) => return parse_move(line, groups),
        Some("arcOn") => {
            line.bump();
            Instruction::ArcOn(parse_weld(line)?)
        }
        Some("arcSet") => {
            line.bump();
            Instruction::ArcSet(parse_weld(line)?)
        }
        Some("arcOff") => {
            line.bump();
            Instruction::ArcOff
        }
        Some("comment") => {
            line.bump();
            let Some(Tok::Str(text)) = line.peek() else {
                return Err(line.error("a quoted comment like \"text\""));
            };
            let text = text.clone();
            line.bump();
            Instruction::Comment(text)
        }
        Some("wait") => {
            line.bump();
            Instruction::Wait { seconds: parse_seconds(line, false)? }
        }
        Some("output") => {
            line.bump();
            let output = parse_io(line)?;
            Instruction::SetOutput { output, on: parse_on_off(line)? }
        }
        Some("pulse") => {
            line.bump();
            let output = parse_io(line)?;
            Instruction::Pulse { output, seconds: parse_seconds(line, true)? }
        }
        Some("waitTask") => {
            line.bump();
            Instruction::WaitTask { task: line.integer("a task number 1..=255", 1)? }
        }
        Some("waitInput") => {
            line.bump();
            let input = parse_io(line)?;
            let on = parse_on_off(line)?;
            let timeout_s =
                if line.eat_word("timeout") { Some(parse_seconds(line, false)?) } else { None };
            Instruction::WaitInput { input, on, timeout_s }
        }
        Some("group") => {
            return Err(
                line.error("an instruction (group lines come before the first instruction)")
            );
        }
        _ => {
            return Err(line.error(
                "an instruction (moveJ, moveL, moveC, arcOn, arcSet, arcOff, comment, wait, output, pulse or waitInput)",
            ));
        }
    };
    line.finish("end of line")?;
    Ok(instruction)
}

/// The interpolation a move keyword asks for; `moveC` parts also read a via point.
#[derive(Clone, Copy, PartialEq)]
enum Interpolation {
    J,
    L,
    C,
}

fn interpolation(word: Option<&str>) -> Option<Interpolation> {
    match word? {
        "moveJ" => Some(Interpolation::J),
        "moveL" => Some(Interpolation::L),
        "moveC" => Some(Interpolation::C),
        _ => None,
    }
}

fn parse_move(line: &mut Line<'_>, groups: &[Group]) -> Result<Instruction, ScriptError> {
    let master =
        interpolation(line.peek_word()).ok_or_else(|| line.error("moveJ, moveL or moveC"))?;
    line.bump();
    let mut moves: Vec<GroupMove> = Vec::new();
    let mut current = master;
    loop {
        let part = parse_part(line, groups, current, &moves)?;
        moves.push(part);
        if !line.eat_punct('+') {
            break;
        }
        current = match interpolation(line.peek_word()) {
            Some(own) => {
                line.bump();
                own
            }
            None => master,
        };
    }
    let mut blend = 0;
    if line.eat_word("blend") {
        let column = line.column();
        blend = line.integer("a blend level 0..=8", 0)?;
        if blend > MAX_BLEND {
            let message = format!("expected a blend level 0..=8, found \"{blend}\"");
            return Err(line.error_at(column, message));
        }
        line.finish("end of line")?;
    }
    line.finish("\"+\", \"blend\" or end of line")?;
    Ok(Instruction::Move { moves, blend })
}

fn parse_part(
    line: &mut Line<'_>,
    groups: &[Group],
    interpolation: Interpolation,
    earlier: &[GroupMove],
) -> Result<GroupMove, ScriptError> {
    let column = line.column();
    let names = || {
        let names: Vec<&str> = groups.iter().map(|g| g.name.as_str()).collect();
        if names.is_empty() { "none declared".to_string() } else { names.join(", ") }
    };
    let index = line
        .peek_word()
        .and_then(|w| groups.iter().position(|g| g.name == w))
        .ok_or_else(|| line.error(&format!("a declared group name ({})", names())))?;
    let group = &groups[index];
    if earlier.iter().any(|m| m.group == index) {
        return Err(line.error_at(
            column,
            format!("expected each group once per move, found \"{}\" again", group.name),
        ));
    }
    line.bump();
    let kind = match interpolation {
        Interpolation::J => MoveKind::J,
        Interpolation::L => MoveKind::L,
        Interpolation::C => {
            if group.kind == GroupKind::Station {
                return Err(line.error_at(
                    column,
                    format!("expected a robot group for moveC, found station \"{}\"", group.name),
                ));
            }
            line.expect_word("via", "\"via\" (moveC goes through a via point)")?;
            let (via, _) = parse_target(line, group)?;
            line.expect_word("to", "\"to\" before the moveC target")?;
            MoveKind::C { via }
        }
    };
    let (target, target_column) = parse_target(line, group)?;
    if let MoveKind::C { via } = &kind {
        let joints = |t: &Target| matches!(t, Target::Joints(_));
        if joints(via) != joints(&target) {
            let (want, got) = if joints(via) {
                ("joints(...)", "pose(...)")
            } else {
                ("pose(...)", "joints(...)")
            };
            return Err(line.error_at(
                target_column,
                format!("expected a {want} target like the via point, found {got}"),
            ));
        }
    }
    let speed = parse_speed(line)?;
    Ok(GroupMove { group: index, kind, target, speed })
}

/// A target for `group` and the column it starts at.
fn parse_target(line: &mut Line<'_>, group: &Group) -> Result<(Target, usize), ScriptError> {
    let column = line.column();
    match line.peek_word() {
        Some("joints") => {
            line.bump();
            line.expect_punct('(', "\"(\" after joints")?;
            let mut values = Vec::new();
            if !line.eat_punct(')') {
                loop {
                    values.push(line.number()?);
                    if line.eat_punct(')') {
                        break;
                    }
                    line.expect_punct(',', "\",\" or \")\"")?;
                }
            }
            if values.len() != group.dof {
                let message = format!(
                    "expected {} joint values for group \"{}\" (dof {}), found {}",
                    group.dof,
                    group.name,
                    group.dof,
                    values.len()
                );
                return Err(line.error_at(column, message));
            }
            Ok((Target::Joints(values), column))
        }
        Some("pose") if group.kind == GroupKind::Station => {
            let message = format!(
                "expected joints(...) for station \"{}\" (stations take joint targets), found \"pose\"",
                group.name
            );
            Err(line.error_at(column, message))
        }
        Some("pose") => {
            line.bump();
            line.expect_punct('(', "\"(\" after pose")?;
            let mut translation_mm = [0.0; 3];
            for (i, slot) in translation_mm.iter_mut().enumerate() {
                if i > 0 {
                    line.expect_punct(',', "\",\" (pose takes x, y, z; w, qx, qy, qz)")?;
                }
                *slot = line.number()?;
            }
            line.expect_punct(';', "\";\" between the translation and the quaternion")?;
            let mut rotation_wxyz = [0.0; 4];
            for (i, slot) in rotation_wxyz.iter_mut().enumerate() {
                if i > 0 {
                    line.expect_punct(',', "\",\" (the quaternion is w, qx, qy, qz)")?;
                }
                *slot = line.number()?;
            }
            line.expect_punct(')', "\")\" after the quaternion")?;
            let norm = rotation_wxyz.iter().map(|v| v * v).sum::<f64>().sqrt();
            if (norm - 1.0).abs() > QUATERNION_TOLERANCE {
                let message = format!(
                    "expected a unit quaternion (norm within 1e-6 of 1), found norm {norm}"
                );
                return Err(line.error_at(column, message));
            }
            let at = line.column();
            let config = if line.eat_word("rconf") {
                line.expect_punct('(', "\"(\" after rconf")?;
                let mut flags = [0i32; 6];
                for (i, slot) in flags.iter_mut().enumerate() {
                    if i > 0 {
                        line.expect_punct(',', "\",\" (rconf takes six flags l, m, n, o, p, q)")?;
                    }
                    *slot = line.integer("a flag 0 or 1", 0)?;
                }
                line.expect_punct(')', "\")\" after the six rconf flags")?;
                let config = ArmConfig::from_rconf(&flags).map_err(|i| {
                    line.error_at(at, format!("expected rconf flags 0 or 1, found {}", flags[i]))
                })?;
                Some(config)
            } else {
                None
            };
            Ok((Target::Pose { translation_mm, rotation_wxyz, config }, column))
        }
        _ => Err(line.error("a target like \"joints(...)\" or \"pose(x, y, z; w, qx, qy, qz)\"")),
    }
}

fn parse_speed(line: &mut Line<'_>) -> Result<Speed, ScriptError> {
    if line.eat_word("relative") {
        let mm_per_s = parse_linear(line, "a relative speed like \"9mm/s\"")?;
        if !line.eat_word("base") {
            return Err(line.error("\"base\" and the base-frame speed after a relative speed"));
        }
        let base_mm_per_s = parse_linear(line, "a base-frame speed like \"16.5mm/s\"")?;
        return Ok(Speed::Relative { mm_per_s, base_mm_per_s });
    }
    let word = line.peek_word().unwrap_or("");
    let speed = if let Some(value) = word.strip_suffix("mm/s").and_then(decimal) {
        if !(value.is_finite() && value > 0.0) {
            return Err(line.error("a linear speed above 0 mm/s"));
        }
        Speed::Linear { mm_per_s: value }
    } else if let Some(value) = word.strip_suffix('%').and_then(decimal) {
        if !(value.is_finite() && value > 0.0 && value <= 100.0) {
            return Err(line.error("a joint speed above 0 % and at most 100 %"));
        }
        Speed::Joint { percent: value }
    } else {
        return Err(line.error("a speed like \"8.5mm/s\" or \"10%\""));
    };
    line.bump();
    Ok(speed)
}

/// A `<number>mm/s` word above 0.
fn parse_linear(line: &mut Line<'_>, expected: &str) -> Result<f64, ScriptError> {
    let word = line.peek_word().unwrap_or("");
    match word.strip_suffix("mm/s").and_then(decimal) {
        Some(v) if v.is_finite() && v > 0.0 => {
            line.bump();
            Ok(v)
        }
        _ => Err(line.error(expected)),
    }
}

/// A `<number>s` word: at least 0 s, or above 0 s when `positive`.
fn parse_seconds(line: &mut Line<'_>, positive: bool) -> Result<f64, ScriptError> {
    let value = line.peek_word().and_then(|w| w.strip_suffix('s')).and_then(decimal);
    match value {
        Some(v) if v.is_finite() && (v > 0.0 || (!positive && v == 0.0)) => {
            line.bump();
            Ok(v)
        }
        _ if positive => Err(line.error("a time above 0 like \"0.3s\"")),
        _ => Err(line.error("a time of at least 0 like \"1.5s\"")),
    }
}

/// A general-purpose I/O number.
fn parse_io(line: &mut Line<'_>) -> Result<u16, ScriptError> {
    let expected = format!("an I/O number 1..={MAX_IO}");
    let n: u16 = line.integer(&expected, 1)?;
    if n > MAX_IO {
        line.pos -= 1;
        return Err(line.error(&expected));
    }
    Ok(n)
}

fn parse_on_off(line: &mut Line<'_>) -> Result<bool, ScriptError> {
    if line.eat_word("on") {
        Ok(true)
    } else if line.eat_word("off") {
        Ok(false)
    } else {
        Err(line.error("\"on\" or \"off\""))
    }
}

fn parse_weld(line: &mut Line<'_>) -> Result<WeldSetting, ScriptError> {
    if line.eat_word("job") {
        return Ok(WeldSetting::Job(line.integer("a job number 0..=4294967295", 0)?));
    }
    if line.eat_word("feed") {
        let value = line.peek_word().and_then(|w| w.strip_suffix("ipm")).and_then(decimal);
        return match value {
            Some(ipm) if ipm.is_finite() && ipm > 0.0 => {
                line.bump();
                Ok(WeldSetting::FeedIpm(ipm))
            }
            _ => Err(line.error("a wire-feed rate above 0 like \"110ipm\"")),
        };
    }
    Err(line.error("\"job N\" or \"feed Xipm\""))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use proptest::collection::vec;
    use proptest::prelude::*;

    const EXAMPLE: &str = r#"# BLADE left, layer 0

waam-motion 1
program BLADE_L000
group r1 robot dof 6 tool 12 pulses_per_deg 1341.380023 1907.674052 1200 1000 1000 500 vmax 3.438 3.316 3.7 6.1 6.1 8.7
group s1 station dof 2 pulses_per_deg 1994.296925 1376.711214 vmax 1.4 2.8
   # an indented comment
moveJ r1 joints(0.1, -0.2, 0.3, 0, 0.5, 0) 10% + s1 joints(0, 1.5) 10%   # approach
moveL r1 joints(0.1,-0.2,0.3,0,0.5,0.25) 8.5mm/s +moveJ s1 joints(0, 1.25) 12.25% blend 2
arcOn job 215
	moveL r1 pose(1000, 0, 500; 0, 0.7071067811865476, 0, 0.7071067811865476) 8mm/s blend 3
arcSet feed 110ipm
moveC r1 via pose(1000, 10, 500; 1, 0, 0, 0) to pose(1010, 10, 500; 1, 0, 0, 0) rconf(0,1,0,0,0,1) 8mm/s + moveL s1 joints(1e-3, -2.5E+0) 50%
moveC r1 via joints(0, 0, 0, 0, 0, 0) to joints(0, 0, 0, 0, 0, 1) 5mm/s blend 0
arcOff
comment "layer \"0\" done \\ # not a comment"
"#;

    /// `EXAMPLE` as `write` spells it.
    const CANONICAL: &str = r#"waam-motion 1
program BLADE_L000
group r1 robot dof 6 tool 12 pulses_per_deg 1341.380023 1907.674052 1200 1000 1000 500 vmax 3.438 3.316 3.7 6.1 6.1 8.7
group s1 station dof 2 pulses_per_deg 1994.296925 1376.711214 vmax 1.4 2.8
moveJ r1 joints(0.1, -0.2, 0.3, 0, 0.5, 0) 10% + s1 joints(0, 1.5) 10%
moveL r1 joints(0.1, -0.2, 0.3, 0, 0.5, 0.25) 8.5mm/s + moveJ s1 joints(0, 1.25) 12.25% blend 2
arcOn job 215
moveL r1 pose(1000, 0, 500; 0, 0.7071067811865476, 0, 0.7071067811865476) 8mm/s blend 3
arcSet feed 110ipm
moveC r1 via pose(1000, 10, 500; 1, 0, 0, 0) to pose(1010, 10, 500; 1, 0, 0, 0) rconf(0, 1, 0, 0, 0, 1) 8mm/s + moveL s1 joints(0.001, -2.5) 50%
moveC r1 via joints(0, 0, 0, 0, 0, 0) to joints(0, 0, 0, 0, 0, 1) 5mm/s
arcOff
comment "layer \"0\" done \\ # not a comment"
"#;

    fn example_program() -> Program {
        let joints = |v: &[f64]| Target::Joints(v.to_vec());
        let part = |group, kind, target, speed| GroupMove { group, kind, target, speed };
        let pct = |percent| Speed::Joint { percent };
        let mm = |mm_per_s| Speed::Linear { mm_per_s };
        let pose = |t: [f64; 3], q: [f64; 4]| Target::Pose {
            translation_mm: t,
            rotation_wxyz: q,
            config: None,
        };
        let h = std::f64::consts::FRAC_1_SQRT_2; // written 0.7071067811865476
        let unit = [1.0, 0.0, 0.0, 0.0];
        Program {
            name: "BLADE_L000".into(),
            groups: vec![
                Group {
                    name: "r1".into(),
                    kind: GroupKind::Robot,
                    dof: 6,
                    tool_number: Some(12),
                    pulses_per_deg: vec![1341.380023, 1907.674052, 1200.0, 1000.0, 1000.0, 500.0],
                    velocity_limits_rad_per_s: vec![3.438, 3.316, 3.7, 6.1, 6.1, 8.7],
                },
                Group {
                    name: "s1".into(),
                    kind: GroupKind::Station,
                    dof: 2,
                    tool_number: None,
                    pulses_per_deg: vec![1994.296925, 1376.711214],
                    velocity_limits_rad_per_s: vec![1.4, 2.8],
                },
            ],
            instructions: vec![
                Instruction::Move {
                    moves: vec![
                        part(0, MoveKind::J, joints(&[0.1, -0.2, 0.3, 0.0, 0.5, 0.0]), pct(10.0)),
                        part(1, MoveKind::J, joints(&[0.0, 1.5]), pct(10.0)),
                    ],
                    blend: 0,
                },
                Instruction::Move {
                    moves: vec![
                        part(0, MoveKind::L, joints(&[0.1, -0.2, 0.3, 0.0, 0.5, 0.25]), mm(8.5)),
                        part(1, MoveKind::J, joints(&[0.0, 1.25]), pct(12.25)),
                    ],
                    blend: 2,
                },
                Instruction::ArcOn(WeldSetting::Job(215)),
                Instruction::Move {
                    moves: vec![part(
                        0,
                        MoveKind::L,
                        pose([1000.0, 0.0, 500.0], [0.0, h, 0.0, h]),
                        mm(8.0),
                    )],
                    blend: 3,
                },
                Instruction::ArcSet(WeldSetting::FeedIpm(110.0)),
                Instruction::Move {
                    moves: vec![
                        part(
                            0,
                            MoveKind::C { via: pose([1000.0, 10.0, 500.0], unit) },
                            Target::Pose {
                                translation_mm: [1010.0, 10.0, 500.0],
                                rotation_wxyz: unit,
                                config: Some(ArmConfig {
                                    lower_arm: true,
                                    beyond_180: [false, false, true],
                                    ..ArmConfig::default()
                                }),
                            },
                            mm(8.0),
                        ),
                        part(1, MoveKind::L, joints(&[0.001, -2.5]), pct(50.0)),
                    ],
                    blend: 0,
                },
                Instruction::Move {
                    moves: vec![part(
                        0,
                        MoveKind::C { via: joints(&[0.0; 6]) },
                        joints(&[0.0, 0.0, 0.0, 0.0, 0.0, 1.0]),
                        mm(5.0),
                    )],
                    blend: 0,
                },
                Instruction::ArcOff,
                Instruction::Comment("layer \"0\" done \\ # not a comment".into()),
            ],
        }
    }

    #[test]
    fn example_parses_to_the_hand_built_program() {
        assert_eq!(parse(EXAMPLE), Ok(example_program()));
    }

    #[test]
    fn writer_gives_the_canonical_text() {
        assert_eq!(write(&example_program()), CANONICAL);
        assert_eq!(parse(CANONICAL), Ok(example_program()));
    }

    #[test]
    fn doc_example_parses() {
        let source = include_str!("script.rs");
        let start = source.find("//! ```text\n").unwrap() + "//! ```text\n".len();
        let end = start + source[start..].find("//! ```").unwrap();
        let example: String = source[start..end]
            .lines()
            .map(|l| format!("{}\n", l.trim_start_matches("//!").trim()))
            .collect();
        let program = parse(&example).unwrap();
        assert_eq!((program.groups.len(), program.instructions.len()), (2, 13));
        let Some(Instruction::StartTask { task: 1, program: sub }) = program.instructions.get(11)
        else {
            panic!("{:?}", program.instructions.get(11));
        };
        assert_eq!((sub.name.as_str(), sub.instructions.len()), ("TURN", 1));
        assert_eq!(sub.groups, program.groups);
        assert_eq!(program.instructions[12], Instruction::WaitTask { task: 1 });
        assert_eq!(parse(&write(&program)), Ok(program));
    }

    #[test]
    fn task_blocks_must_close_and_open() {
        let head = "waam-motion 1\nprogram P\ngroup s1 station dof 2 pulses_per_deg 1 1 vmax 1 1\n";
        let e = parse(&format!("{head}startTask 1 T\nwait 1s\n")).unwrap_err();
        assert_eq!(e.line, 4, "{e:?}");
        assert!(e.message.contains("no endTask"), "{e:?}");
        let e = parse(&format!("{head}endTask\n")).unwrap_err();
        assert_eq!(e.line, 4, "{e:?}");
        let e = parse(&format!("{head}startTask 0 T\nendTask\n")).unwrap_err();
        assert_eq!((e.line, e.column), (4, 11), "{e:?}");
        // Nested blocks write and read back.
        let p = parse(&format!(
            "{head}startTask 1 A\n startTask 2 \"B b\"\n  wait 1s\n endTask\n waitTask 2\nendTask\n"
        ))
        .unwrap();
        assert_eq!(parse(&write(&p)), Ok(p));
    }

    #[test]
    fn crlf_bom_and_quoted_names() {
        let text = "\u{feff}waam-motion 1\r\nprogram \"part #2 \\\"left\\\"\"\r\narcOff\r\n";
        let program = parse(text).unwrap();
        assert_eq!(program.name, "part #2 \"left\"");
        assert_eq!(program.instructions, vec![Instruction::ArcOff]);
        assert_eq!(parse(&write(&program)), Ok(program));
    }

    #[test]
    fn numbers_are_short_and_exact() {
        for (value, text) in [
            (0.0, "0"),
            (-0.0, "-0"),
            (1.0, "1"),
            (0.1, "0.1"),
            (0.00001, "0.00001"),
            (1e-7, "1e-7"),
            (-1.5e300, "-1.5e300"),
            (1e16, "1e16"),
            (9999999999999998.0, "9999999999999998"),
            (f64::MIN_POSITIVE, "2.2250738585072014e-308"),
        ] {
            assert_eq!(number_text(value), text);
            assert_eq!(decimal(text), Some(value));
        }
    }

    const BASE: &str = "waam-motion 1\nprogram P\n\
        group r1 robot dof 2 pulses_per_deg 1 1 vmax 1 1\n\
        group s1 station dof 1 pulses_per_deg 1 vmax 1\n";

    /// The error of `text`, checked to be at `line`, `column`; returns the message.
    #[track_caller]
    fn error_at(text: &str, line: usize, column: usize) -> String {
        let error = parse(text).unwrap_err();
        assert_eq!((error.line, error.column), (line, column), "{error}");
        error.message
    }

    /// The error of `BASE` plus one instruction line (line 5).
    #[track_caller]
    fn move_error(instruction: &str, column: usize) -> String {
        error_at(&format!("{BASE}{instruction}\n"), 5, column)
    }

    #[test]
    fn header_and_program_errors() {
        assert_eq!(error_at("", 1, 1), "expected the header \"waam-motion 1\", found end of input");
        assert_eq!(error_at("waam-motion 2\n", 1, 13), "expected format version 1, found \"2\"");
        assert_eq!(
            error_at("\n# c\nprogram P\n", 3, 1),
            "expected the header \"waam-motion 1\", found \"program\""
        );
        assert_eq!(
            error_at("waam-motion 1\n", 2, 1),
            "expected the program line \"program NAME\", found end of input"
        );
        assert_eq!(
            error_at("waam-motion 1\nprogram \"\"\n", 2, 9),
            "expected a non-empty program name, found \"\""
        );
        error_at("waam-motion 1\nprogram \"abc\n", 2, 9);
        error_at("waam-motion 1\nprogram a b\n", 2, 11);
    }

    #[test]
    fn group_errors() {
        let group = |line: &str, column| error_at(&format!("{BASE}{line}\n"), 5, column);
        assert_eq!(
            group("group r1 robot dof 1 pulses_per_deg 1 vmax 1", 7),
            "expected a new group name, found \"r1\" a second time"
        );
        group("group moveJ robot dof 1 pulses_per_deg 1 vmax 1", 7);
        group("group 1r robot dof 1 pulses_per_deg 1 vmax 1", 7);
        group("group r2 arm dof 1 pulses_per_deg 1 vmax 1", 10);
        group("group r2 robot dof 0 pulses_per_deg vmax", 20);
        assert_eq!(
            group("group r2 robot dof 1 tool 256 pulses_per_deg 1 vmax 1", 27),
            "expected a tool number 0..=255, found \"256\""
        );
        assert_eq!(
            group("group r2 robot dof 2 pulses_per_deg 1 vmax 1 1", 39),
            "expected pulses_per_deg value 2 of 2 (a number above 0), found \"vmax\""
        );
        group("group r2 robot dof 1 pulses_per_deg -1 vmax 1", 37);
        group("group r2 robot dof 1 pulses_per_deg 1 vmax 0", 44);
        group("group r2 robot dof 1 pulses_per_deg 1 vmax 1 2", 46);
        group("group s2 station dof 1 tool 3 pulses_per_deg 1 vmax 1", 24);
        // Groups come before the instructions.
        error_at(&format!("{BASE}arcOff\ngroup r2 robot dof 1 pulses_per_deg 1 vmax 1\n"), 6, 1);
    }

    #[test]
    fn move_errors() {
        assert_eq!(
            move_error("moveJ r9 joints(0, 0) 10%", 7),
            "expected a declared group name (r1, s1), found \"r9\""
        );
        assert_eq!(
            move_error("moveJ", 6),
            "expected a declared group name (r1, s1), found end of line"
        );
        assert_eq!(
            move_error("moveJ r1 joints(0, 0) 10% + r1 joints(0, 0) 10%", 29),
            "expected each group once per move, found \"r1\" again"
        );
        assert_eq!(
            move_error("moveJ r1 joints(0) 10%", 10),
            "expected 2 joint values for group \"r1\" (dof 2), found 1"
        );
        move_error("moveL s1 pose(0, 0, 0; 1, 0, 0, 0) 5mm/s", 10);
        move_error("moveL r1 joints(0, 0) 5mm/s + s1 pose(0, 0, 0; 1, 0, 0, 0) 5mm/s", 34);
        assert_eq!(
            move_error("moveC s1 via joints(0) to joints(1) 5mm/s", 7),
            "expected a robot group for moveC, found station \"s1\""
        );
        move_error("moveJ r1 joints(0, 0) 5mm/s + moveC s1 via joints(0) to joints(1) 5mm/s", 37);
        assert_eq!(
            move_error("moveC r1 via joints(0, 0) to pose(0, 0, 0; 1, 0, 0, 0) 5mm/s", 30),
            "expected a joints(...) target like the via point, found pose(...)"
        );
        move_error("moveC r1 joints(0, 0) 5mm/s", 10);
        assert_eq!(
            move_error("moveL r1 pose(0, 0, 0; 1, 0, 0, 0) rconf(1, 2, 0, 0, 0, 0) 5mm/s", 36),
            "expected rconf flags 0 or 1, found 2"
        );
        move_error("moveL r1 pose(0, 0, 0; 1, 0, 0, 0) rconf(1, 0) 5mm/s", 46);
        assert_eq!(
            move_error("moveJ r1 joints(0, 0) fast", 23),
            "expected a speed like \"8.5mm/s\" or \"10%\", found \"fast\""
        );
        move_error("moveJ r1 joints(0, 0) 150%", 23);
        move_error("moveJ r1 joints(0, 0) 0%", 23);
        move_error("moveJ r1 joints(0, 0) -0mm/s", 23);
        move_error("moveJ r1 joints(0, 0) 1e999mm/s", 23);
        move_error("moveJ r1 joints(0, 0)", 22);
        assert_eq!(
            move_error("moveJ r1 joints(0, 0) 10% blend 9", 33),
            "expected a blend level 0..=8, found \"9\""
        );
        move_error("moveJ r1 joints(0, 0) 10% blend 1.5", 33);
        move_error("moveJ r1 joints(0, 0) 10% s1", 27);
        assert_eq!(
            move_error("moveJ r1 joints(NaN, 0) 10%", 17),
            "expected a finite number, found \"NaN\""
        );
        move_error("moveJ r1 joints(1e999, 0) 10%", 17);
        move_error("moveJ r1 joints(inf, 0) 10%", 17);
        move_error("moveJ r1 joints(0 0) 10%", 19);
        assert!(
            move_error("moveL r1 pose(0, 0, 0; 1, 1, 0, 0) 5mm/s", 10).contains("unit quaternion")
        );
        move_error("moveL r1 pose(0, 0, 0; 0.5, 0.5, 0.5, 0.500003) 5mm/s", 10);
        move_error("moveL r1 pose(0, 0, 0, 1, 0, 0, 0) 5mm/s", 22);
        move_error("\tmoveJ r9 joints(0, 0) 10%", 8);
    }

    #[test]
    fn other_instruction_errors() {
        move_error("weld on", 1);
        move_error("comment text", 9);
        move_error("comment \"abc", 9);
        move_error("comment \"a\\b\"", 11);
        move_error("arcOn 215", 7);
        move_error("arcOn job 4294967296", 11);
        move_error("arcSet feed 0ipm", 13);
        move_error("arcSet feed 110", 13);
        move_error("arcOff now", 8);
    }

    #[test]
    fn quaternion_within_tolerance_is_accepted() {
        let text = format!("{BASE}moveL r1 pose(0, 0, 0; 0.5, 0.5, 0.5, 0.5000009) 5mm/s\n");
        assert!(parse(&text).is_ok());
    }

    // ---- property tests ----------------------------------------------------------------

    fn finite() -> impl Strategy<Value = f64> {
        use proptest::num::f64 as f;
        prop_oneof![
            3 => -1e4..1e4f64,
            2 => (-1000i32..1000).prop_map(f64::from),
            2 => f::POSITIVE | f::NEGATIVE | f::NORMAL | f::SUBNORMAL | f::ZERO,
            1 => prop::sample::select(vec![0.0, -0.0, 1e-5, 9.999999999999999e-6, 1e16, f64::MAX, -f64::MAX, 5e-324]),
        ]
    }

    fn positive() -> impl Strategy<Value = f64> {
        finite().prop_map(f64::abs).prop_filter("above 0", |v| *v > 0.0)
    }

    fn percent() -> impl Strategy<Value = f64> {
        prop_oneof![
            (0.0..=100.0f64).prop_filter("above 0", |v| *v > 0.0),
            prop::sample::select(vec![100.0, 5e-324, 1e-300, 99.99999999999999]),
        ]
    }

    fn quaternion() -> impl Strategy<Value = [f64; 4]> {
        prop_oneof![
            prop::array::uniform4(-1.0..1.0f64)
                .prop_map(|q| (q, q.iter().map(|v| v * v).sum::<f64>().sqrt()))
                .prop_filter("not tiny", |(_, n)| *n > 0.1)
                .prop_map(|(q, n)| q.map(|v| v / n)),
            Just([1.0, 0.0, 0.0, 0.0]),
            Just([-0.0, 0.0, -1.0, 0.0]),
        ]
    }

    fn group_strategy(name: String) -> impl Strategy<Value = Group> {
        (any::<bool>(), 1usize..=7).prop_flat_map(move |(robot, dof)| {
            let name = name.clone();
            (proptest::option::of(any::<u8>()), vec(positive(), dof), vec(positive(), dof))
                .prop_map(move |(tool, pulses_per_deg, velocity_limits_rad_per_s)| Group {
                    name: name.clone(),
                    kind: if robot { GroupKind::Robot } else { GroupKind::Station },
                    dof,
                    tool_number: if robot { tool } else { None },
                    pulses_per_deg,
                    velocity_limits_rad_per_s,
                })
        })
    }

    fn target_strategy(dof: usize, pose: bool) -> BoxedStrategy<Target> {
        if pose {
            (prop::array::uniform3(finite()), quaternion(), prop::option::of(0u8..64))
                .prop_map(|(translation_mm, rotation_wxyz, config)| Target::Pose {
                    translation_mm,
                    rotation_wxyz,
                    config: config.map(|bits: u8| {
                        let flags = [0, 1, 2, 3, 4, 5].map(|b| i32::from(bits & (1 << b) != 0));
                        ArmConfig::from_rconf(&flags).unwrap()
                    }),
                })
                .boxed()
        } else {
            vec(finite(), dof).prop_map(Target::Joints).boxed()
        }
    }

    fn group_move_strategy(index: usize, group: &Group) -> BoxedStrategy<GroupMove> {
        let robot = group.kind == GroupKind::Robot;
        let dof = group.dof;
        let speed = prop_oneof![
            positive().prop_map(|mm_per_s| Speed::Linear { mm_per_s }),
            percent().prop_map(|percent| Speed::Joint { percent }),
            (positive(), positive())
                .prop_map(|(mm_per_s, base_mm_per_s)| Speed::Relative { mm_per_s, base_mm_per_s }),
        ];
        (0..if robot { 3 } else { 2 }, any::<bool>())
            .prop_flat_map(move |(kind, pose)| {
                let pose = pose && robot;
                let via = if kind == 2 {
                    target_strategy(dof, pose).prop_map(Some).boxed()
                } else {
                    Just(None).boxed()
                };
                (Just(kind), via, target_strategy(dof, pose), speed.clone())
            })
            .prop_map(move |(kind, via, target, speed)| GroupMove {
                group: index,
                kind: match (kind, via) {
                    (0, _) => MoveKind::J,
                    (_, Some(via)) => MoveKind::C { via },
                    _ => MoveKind::L,
                },
                target,
                speed,
            })
            .boxed()
    }

    fn weld_strategy() -> impl Strategy<Value = WeldSetting> {
        prop_oneof![
            any::<u32>().prop_map(WeldSetting::Job),
            positive().prop_map(WeldSetting::FeedIpm)
        ]
    }

    fn instruction_strategy(groups: Vec<Group>) -> BoxedStrategy<Instruction> {
        let n = groups.len();
        let moves = (Just((0..n).collect::<Vec<_>>()).prop_shuffle(), 1..=n, 0..=MAX_BLEND)
            .prop_flat_map(move |(order, count, blend)| {
                let parts: Vec<_> =
                    order[..count].iter().map(|&i| group_move_strategy(i, &groups[i])).collect();
                (parts, Just(blend))
            })
            .prop_map(|(moves, blend)| Instruction::Move { moves, blend });
        prop_oneof![
            5 => moves,
            1 => weld_strategy().prop_map(Instruction::ArcOn),
            1 => weld_strategy().prop_map(Instruction::ArcSet),
            1 => Just(Instruction::ArcOff),
            1 => r"[^\r\n]{0,24}".prop_map(Instruction::Comment),
            1 => (0.0..100.0f64).prop_map(|seconds| Instruction::Wait { seconds }),
            1 => (1..=MAX_IO, any::<bool>())
                .prop_map(|(output, on)| Instruction::SetOutput { output, on }),
            1 => (1..=MAX_IO, 1e-3..10.0f64)
                .prop_map(|(output, seconds)| Instruction::Pulse { output, seconds }),
            1 => (1..=MAX_IO, any::<bool>(), proptest::option::of(0.0..60.0f64))
                .prop_map(|(input, on, timeout_s)| Instruction::WaitInput { input, on, timeout_s }),
        ]
        .boxed()
    }

    fn group_names() -> impl Strategy<Value = Vec<String>> {
        let name = prop_oneof![
            prop::sample::select(vec![
                "r1", "s1", "r2", "via", "to", "blend", "joints", "pose", "robot", "group", "tool",
                "_"
            ])
            .prop_map(String::from),
            "[A-Za-z_][A-Za-z0-9_]{0,6}"
                .prop_filter("not a move keyword", |s| !MOVE_KEYWORDS.contains(&s.as_str())),
        ];
        vec(name, 1..=3).prop_filter("unique", |names| {
            names.iter().enumerate().all(|(i, a)| names[..i].iter().all(|b| a != b))
        })
    }

    fn program_strategy() -> impl Strategy<Value = Program> {
        let name = prop_oneof![
            "[A-Za-z0-9_.-]{1,12}",
            r"[^\r\n]{1,16}",
            Just(" ".to_string()),
            Just("a \"q\" \\ # b".to_string()),
        ];
        (name, group_names())
            .prop_flat_map(|(name, names)| {
                let groups: Vec<_> = names.into_iter().map(group_strategy).collect();
                (Just(name), groups)
            })
            .prop_flat_map(|(name, groups)| {
                let instructions = vec(instruction_strategy(groups.clone()), 0..10);
                (Just(name), Just(groups), instructions)
            })
            .prop_map(|(name, groups, instructions)| Program { name, groups, instructions })
    }

    /// Whatever parses is valid, so it must survive a write and parse unchanged.
    fn check_accepted(text: &str) -> Result<(), TestCaseError> {
        if let Ok(program) = parse(text) {
            prop_assert_eq!(parse(&write(&program)), Ok(program));
        }
        Ok(())
    }

    proptest! {
        #[test]
        fn round_trip(program in program_strategy()) {
            let text = write(&program);
            prop_assert_eq!(parse(&text), Ok(program), "{}", text);
        }

        #[test]
        fn arbitrary_text_never_panics(text in any::<String>()) {
            check_accepted(&text)?;
        }

        #[test]
        fn token_soup_never_panics(tokens in vec(prop::sample::select(vec![
            "moveJ", "moveL", "moveC", "r1", "s1", "via", "to", "joints(", "pose(", "0", "-1.5", "1e-3",
            "1e999", ",", ";", ")", "+", "10%", "8mm/s", "blend", "3", "arcOn", "arcSet", "arcOff",
            "job", "feed", "110ipm", "comment", "\"x\"", "\"", "#", "\n", "group", "robot", "station",
            "dof", "tool", "pulses_per_deg", "vmax", "1", "2",
        ]), 0..40)) {
            let text = format!("{BASE}{}", tokens.join(" "));
            check_accepted(&text)?;
        }

        #[test]
        fn mutated_scripts_never_panic(
            program in program_strategy(),
            at in any::<prop::sample::Index>(),
            action in 0..3u8,
            c in prop_oneof![
                any::<char>(),
                prop::sample::select(vec!['(', ')', ',', ';', '+', '-', '#', '"', '\\', ' ', '\n', '\r', '0', '9', '.', 'e', '%', 'x']),
            ],
        ) {
            let mut chars: Vec<char> = write(&program).chars().collect();
            let i = at.index(chars.len());
            match action {
                0 => { chars.remove(i); }
                1 => chars[i] = c,
                _ => chars.insert(i, c),
            }
            let text: String = chars.into_iter().collect();
            check_accepted(&text)?;
        }
    }
}
