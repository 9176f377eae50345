//! The operator's terminal, shared by the live status line and the log: a log line is written
//! on a line of its own (the status line is cleared first and drawn again after it), so the
//! two never run into each other. The RT thread writes to neither.

use std::io::{self, Write};
use std::sync::{Mutex, PoisonError};

/// Erases the terminal's current line and returns the cursor to its start.
const CLEAR_LINE: &[u8] = b"\r\x1b[2K";

/// A terminal on `out` with at most one status line at its bottom.
pub struct Terminal<W: Write> {
    inner: Mutex<Inner<W>>,
}

struct Inner<W> {
    out: W,
    /// The status line on screen now, if any.
    status: Option<String>,
}

impl<W: Write> Terminal<W> {
    pub const fn new(out: W) -> Self {
        Terminal {
            inner: Mutex::new(Inner { out, status: None }),
        }
    }

    /// Replaces the status line with `line` (one line, no newline).
    pub fn draw_status(&self, line: &str) {
        let mut t = self.lock();
        let Inner { out, status } = &mut *t;
        let _ = out.write_all(CLEAR_LINE);
        let _ = out.write_all(line.as_bytes());
        let _ = out.flush();
        *status = Some(line.to_string());
    }

    /// Leaves the status line on screen and moves below it (at the end of a run).
    pub fn end_status(&self) {
        let mut t = self.lock();
        if t.status.take().is_some() {
            let _ = t.out.write_all(b"\n");
            let _ = t.out.flush();
        }
    }

    /// Writes complete log text above the status line.
    fn write_log(&self, text: &[u8]) -> io::Result<()> {
        let mut t = self.lock();
        let Inner { out, status } = &mut *t;
        if status.is_some() {
            out.write_all(CLEAR_LINE)?;
        }
        out.write_all(text)?;
        if let Some(line) = status {
            out.write_all(line.as_bytes())?;
        }
        out.flush()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner<W>> {
        self.inner.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

/// Standard error, as a value a `static` can hold.
pub struct Stderr;

impl Write for Stderr {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        io::stderr().write(buf)
    }

    fn flush(&mut self) -> io::Result<()> {
        io::stderr().flush()
    }
}

/// The daemon's terminal: standard error.
pub static STDERR: Terminal<Stderr> = Terminal::new(Stderr);

/// The log's writer: each log event arrives as one write of whole lines.
pub struct LogWriter<W: Write + 'static>(&'static Terminal<W>);

impl<W: Write + 'static> Write for LogWriter<W> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.0.write_log(buf)?;
        Ok(buf.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

/// For `tracing_subscriber::fmt().with_writer(..)`: the log goes through [`STDERR`].
pub fn log_writer() -> LogWriter<Stderr> {
    LogWriter(&STDERR)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn screen(t: &Terminal<Vec<u8>>) -> String {
        String::from_utf8(t.lock().out.clone()).expect("text")
    }

    #[test]
    fn a_log_line_clears_the_status_line_and_draws_it_again_below() {
        let t: &'static Terminal<Vec<u8>> = Box::leak(Box::new(Terminal::new(Vec::new())));
        t.draw_status("run proposed |q-q_d| 0.0021");
        LogWriter(t).write_all(b"INFO state ramp -> run\n").unwrap();
        assert_eq!(
            screen(t),
            "\r\x1b[2Krun proposed |q-q_d| 0.0021\r\x1b[2KINFO state ramp -> run\nrun proposed |q-q_d| 0.0021"
        );
        t.end_status();
        assert!(screen(t).ends_with("0.0021\n"));
        // No status line: the log passes unchanged.
        LogWriter(t).write_all(b"INFO stopping\n").unwrap();
        assert!(screen(t).ends_with("0.0021\nINFO stopping\n"));
    }
}
