//! Allocation-free helpers the text readers share: a line iterator with 1-based line numbers,
//! whitespace tokens, and number parsing straight from byte slices.

/// Lines of `bytes` as `(line_number, content)`, 1-based, without the `\n` or a trailing `\r`.
///
/// Yields borrowed slices, so a reader that walks a large file allocates nothing per line.
pub(super) struct Lines<'a> {
    bytes: &'a [u8],
    pos: usize,
    line: usize,
}

impl<'a> Lines<'a> {
    /// Starts at byte `pos` of `bytes`, which is on line `first_line`.
    pub(super) fn new(bytes: &'a [u8], pos: usize, first_line: usize) -> Self {
        Self {
            bytes,
            pos,
            line: first_line,
        }
    }

    /// The byte where the next line starts (just past the last `\n` returned).
    pub(super) fn pos(&self) -> usize {
        self.pos
    }
}

impl<'a> Iterator for Lines<'a> {
    type Item = (usize, &'a [u8]);

    fn next(&mut self) -> Option<Self::Item> {
        if self.pos >= self.bytes.len() {
            return None;
        }
        let rest = &self.bytes[self.pos..];
        let (content, advance) = match rest.iter().position(|&b| b == b'\n') {
            Some(i) => (&rest[..i], i + 1),
            None => (rest, rest.len()),
        };
        let content = content.strip_suffix(b"\r").unwrap_or(content);
        self.pos += advance;
        let n = self.line;
        self.line += 1;
        Some((n, content))
    }
}

/// Whitespace-separated tokens across lines, with the 1-based line of each; for bodies (PLY
/// ASCII, VTK ASCII) whose values may wrap lines.
#[derive(Clone)]
pub(super) struct Tokens<'a> {
    pub(super) bytes: &'a [u8],
    pub(super) pos: usize,
    /// Line of `pos`.
    pub(super) line: usize,
}

impl<'a> Tokens<'a> {
    pub(super) fn new(bytes: &'a [u8], pos: usize, line: usize) -> Self {
        Self { bytes, pos, line }
    }

    /// The next token and its line, or `None` at the end.
    pub(super) fn next_token(&mut self) -> Option<(usize, &'a [u8])> {
        while let Some(&b) = self.bytes.get(self.pos) {
            if !b.is_ascii_whitespace() {
                break;
            }
            if b == b'\n' {
                self.line += 1;
            }
            self.pos += 1;
        }
        let start = self.pos;
        while let Some(&b) = self.bytes.get(self.pos) {
            if b.is_ascii_whitespace() {
                break;
            }
            self.pos += 1;
        }
        (self.pos > start).then(|| (self.line, &self.bytes[start..self.pos]))
    }

    /// Moves past the rest of the current line (its `\n` included); binary data starts there.
    pub(super) fn skip_line(&mut self) {
        match self.bytes[self.pos.min(self.bytes.len())..]
            .iter()
            .position(|&b| b == b'\n')
        {
            Some(i) => {
                self.pos += i + 1;
                self.line += 1;
            }
            None => self.pos = self.bytes.len(),
        }
    }
}

/// Whitespace-separated tokens of one line (or any byte slice).
pub(super) fn tokens(line: &[u8]) -> impl Iterator<Item = &[u8]> {
    line.split(|b| b.is_ascii_whitespace())
        .filter(|t| !t.is_empty())
}

/// Parses a decimal or exponent-form number; `nan`, `inf` and `infinity` parse too (callers
/// reject them with a located error rather than a vague syntax error).
pub(super) fn parse_f64(token: &[u8]) -> Option<f64> {
    // `str::parse::<f64>` is a correct, fast (Eisel-Lemire) parser; the UTF-8 check on a short
    // ASCII token is cheap, so there is no reason to hand-write float parsing.
    std::str::from_utf8(token).ok()?.parse().ok()
}

/// Parses an optionally signed decimal integer without overflow.
pub(super) fn parse_i64(token: &[u8]) -> Option<i64> {
    std::str::from_utf8(token).ok()?.parse().ok()
}

/// Shows a token in an error message, shortened and with non-printable bytes escaped.
pub(super) fn show(token: &[u8]) -> String {
    let cut = &token[..token.len().min(40)];
    let mut s: String = cut.escape_ascii().to_string();
    if token.len() > cut.len() {
        s.push_str("...");
    }
    s
}

/// Appends `x` in the shortest text that parses back to the same `f64`.
///
/// `{:?}` is Rust's shortest round-trip form and switches to exponent notation for very large
/// or small magnitudes (where `{}` would print hundreds of digits).
pub(super) fn push_f64(out: &mut Vec<u8>, x: f64) {
    use std::io::Write;
    // -0.0 and 0.0 are the same position; write one spelling.
    let x = if x == 0.0 { 0.0 } else { x };
    let _ = write!(out, "{x:?}");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_number_from_one_and_strip_crlf() {
        let got: Vec<_> = Lines::new(b"a\r\nb\n\nc", 0, 1).collect();
        assert_eq!(
            got,
            vec![
                (1, &b"a"[..]),
                (2, &b"b"[..]),
                (3, &b""[..]),
                (4, &b"c"[..])
            ]
        );
    }

    #[test]
    fn shortest_f64_text_round_trips() {
        for x in [
            0.1,
            1.0 / 3.0,
            -2.5e-300,
            1.7976931348623157e308,
            5e-324,
            123456.789,
        ] {
            let mut out = Vec::new();
            push_f64(&mut out, x);
            assert_eq!(
                parse_f64(&out),
                Some(x),
                "{}",
                String::from_utf8_lossy(&out)
            );
        }
        let mut out = Vec::new();
        push_f64(&mut out, -0.0);
        assert_eq!(out, b"0.0");
    }

    #[test]
    fn tokens_skip_runs_of_whitespace() {
        let got: Vec<_> = tokens(b"  v\t1  2 \x0c3 ").collect();
        assert_eq!(got, vec![&b"v"[..], b"1", b"2", b"3"]);
    }
}
