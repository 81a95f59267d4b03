//! A client's byte stream cut into command lines. The state lives here, outside the
//! `select!` of the client task: the task reads with `AsyncReadExt::read`, which is
//! cancel safe (a branch that loses the race has read nothing), and hands the bytes to
//! [`CommandLines::push`]. So a command split across any number of writes and pauses is
//! executed once, whole, and an oversize line is discarded up to its newline and answered
//! once, whatever the kernel and the telemetry sender do in between.

use crate::protocol::MAX_COMMAND_BYTES;

/// One line out of the stream: the command's text, or why it cannot be one.
pub type Line = Result<String, String>;

/// The bytes received and not yet a whole line.
#[derive(Debug, Default)]
pub struct CommandLines {
    buf: Vec<u8>,
    /// In an oversize line: everything up to its newline is dropped.
    discarding: bool,
}

impl CommandLines {
    /// Takes bytes as they came.
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// The next whole line, if one is in. A line over [`MAX_COMMAND_BYTES`] is never
    /// kept (at most that much is buffered) and comes out once, at its newline, as an
    /// error.
    pub fn pop(&mut self) -> Option<Line> {
        match self.buf.iter().position(|&b| b == b'\n') {
            Some(i) => {
                let line: Vec<u8> = self.buf.drain(..=i).collect();
                if std::mem::take(&mut self.discarding) || i > MAX_COMMAND_BYTES {
                    return Some(Err(format!(
                        "command longer than {MAX_COMMAND_BYTES} bytes: ignored"
                    )));
                }
                Some(
                    String::from_utf8(line)
                        .map(|s| s.trim_end().to_string())
                        .map_err(|_| "command is not UTF-8".to_string()),
                )
            }
            None => {
                if self.buf.len() > MAX_COMMAND_BYTES {
                    // Its tail, when it comes, belongs to the same line: never a command.
                    self.discarding = true;
                    self.buf.clear();
                }
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all(c: &mut CommandLines) -> Vec<Line> {
        std::iter::from_fn(|| c.pop()).collect()
    }

    #[test]
    fn a_command_in_pieces_comes_out_once_whole() {
        let mut c = CommandLines::default();
        let text = br#"{"cmd":"estop"}"#;
        for piece in text.chunks(3) {
            c.push(piece);
            assert_eq!(c.pop(), None, "no line before its newline");
        }
        c.push(b"\n{\"cmd\":\"st");
        assert_eq!(all(&mut c), vec![Ok(r#"{"cmd":"estop"}"#.to_string())]);
        c.push(b"op\"}\r\n");
        assert_eq!(all(&mut c), vec![Ok(r#"{"cmd":"stop"}"#.to_string())]);
    }

    #[test]
    fn an_oversize_line_is_answered_once_and_its_tail_never_runs() {
        let mut c = CommandLines::default();
        c.push(&vec![b'x'; 100_000]);
        assert_eq!(c.pop(), None);
        // The same line goes on after a pause, ending in a valid command.
        c.push(br#"{"cmd":"enable","id":9}"#);
        assert_eq!(c.pop(), None);
        c.push(b"\n{\"cmd\":\"stop\"}\n");
        let lines = all(&mut c);
        assert_eq!(lines.len(), 2, "{lines:?}");
        assert!(lines[0].as_ref().unwrap_err().contains("longer than 4096"));
        assert_eq!(lines[1], Ok(r#"{"cmd":"stop"}"#.to_string()));
    }

    #[test]
    fn a_line_of_exactly_the_limit_is_a_command() {
        let mut c = CommandLines::default();
        let mut line = vec![b' '; MAX_COMMAND_BYTES];
        line[..14].copy_from_slice(br#"{"cmd":"stop"}"#);
        c.push(&line);
        c.push(b"\n");
        assert_eq!(all(&mut c), vec![Ok(r#"{"cmd":"stop"}"#.to_string())]);
        c.push(&vec![b' '; MAX_COMMAND_BYTES + 1]);
        c.push(b"\n");
        assert!(all(&mut c)[0].is_err());
    }
}
