//! Line framing over arbitrary byte chunks.
//!
//! A line starts at `$` or `!` (NMEA), `#` or `%` (NovAtel long/short header) and ends at
//! `\r`, `\n` or any other byte outside printable ASCII, so binary noise and NUL cannot
//! hide inside a line. `$`, `!` and `#` also end a line and start the next one: serial
//! captures glue a truncated sentence to the next, and handing the old part to the
//! parser (rather than dropping it) keeps a complete sentence that merely lost its line
//! end. `%` does not, as it may appear in text. Everything outside lines is junk.

/// Longest line kept, in bytes without the line end. The sentences decoded here stay far
/// below it (NMEA allows 82, NovAtel INSPVAXA is about 300); longer NovAtel logs (RANGEA…)
/// are not decoded anyway.
pub const MAX_LINE: usize = 512;

pub(crate) struct Framer {
    buf: [u8; MAX_LINE],
    len: usize,
    state: State,
    /// The buffer holds a line handed out by the last call; clear it before reuse.
    handed_out: bool,
    /// The start character that ended the handed-out line: it begins the next one.
    carry: Option<u8>,
    pub junk_bytes: u64,
    pub overlong_lines: u64,
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum State {
    Idle,
    Line,
    /// Inside an over-long line: drop everything up to its line end.
    Skip,
}

impl Default for Framer {
    fn default() -> Framer {
        Framer {
            buf: [0; MAX_LINE],
            len: 0,
            state: State::Idle,
            handed_out: false,
            carry: None,
            junk_bytes: 0,
            overlong_lines: 0,
        }
    }
}

fn is_eol(b: u8) -> bool {
    b == b'\r' || b == b'\n'
}

fn restarts(b: u8) -> bool {
    matches!(b, b'$' | b'!' | b'#')
}

impl Framer {
    /// Consumes `input` up to the end of the next complete line and returns it (without
    /// its line end), or consumes all of `input` and returns `None`.
    pub fn next_line(&mut self, input: &mut &[u8]) -> Option<&[u8]> {
        self.recycle();
        while let Some((&b, rest)) = input.split_first() {
            *input = rest;
            match self.state {
                State::Idle if restarts(b) || b == b'%' => self.begin(b),
                State::Idle => self.junk_bytes += u64::from(!is_eol(b)),
                // a start character ends the over-long line as it ends any other
                State::Skip if restarts(b) => self.begin(b),
                State::Skip => {
                    if is_eol(b) {
                        self.state = State::Idle;
                    }
                }
                State::Line if (0x20..0x7f).contains(&b) && !restarts(b) => {
                    if self.len == MAX_LINE {
                        self.overlong_lines += 1;
                        self.state = State::Skip;
                    } else {
                        self.buf[self.len] = b;
                        self.len += 1;
                    }
                }
                State::Line => {
                    if restarts(b) {
                        self.carry = Some(b);
                    } else if !is_eol(b) {
                        self.junk_bytes += 1;
                    }
                    self.handed_out = true;
                    return Some(&self.buf[..self.len]);
                }
            }
        }
        None
    }

    /// At the end of the stream: the pending line, if any, however incomplete.
    pub fn finish(&mut self) -> Option<&[u8]> {
        self.recycle();
        if self.state != State::Line {
            self.state = State::Idle;
            return None;
        }
        self.handed_out = true;
        Some(&self.buf[..self.len])
    }

    fn recycle(&mut self) {
        if self.handed_out {
            self.handed_out = false;
            self.state = State::Idle;
            if let Some(b) = self.carry.take() {
                self.begin(b);
            }
        }
    }

    fn begin(&mut self, b: u8) {
        self.buf[0] = b;
        self.len = 1;
        self.state = State::Line;
    }
}
