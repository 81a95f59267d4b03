//! The driver's log, through `tracing`: levels, `RUST_LOG` (or `--log-level`), and a
//! format for where the lines go. On a terminal or a file: an RFC 3339 UTC timestamp,
//! the level and the message. Under systemd (`$JOURNAL_STREAM` set, stderr connected
//! to the journal): no timestamp (the journal keeps its own) and the syslog priority as
//! an `<N>` prefix, which journald reads (`sd-daemon(3)`), so `journalctl -p warning`
//! shows what it should.

use std::fmt;

use tracing::{Event, Level, Subscriber};
use tracing_subscriber::EnvFilter;
use tracing_subscriber::fmt::format::{FormatEvent, FormatFields, Writer};
use tracing_subscriber::fmt::{FmtContext, FormattedFields};
use tracing_subscriber::registry::LookupSpan;

/// Installs the process's logger: `level` (`error`, `warn`, `info`, `debug`, `trace`,
/// or any `RUST_LOG` directive) when given, else `RUST_LOG`, else `info`.
pub fn init(level: Option<&str>) -> Result<(), String> {
    let filter = match level {
        Some(l) => EnvFilter::try_new(l).map_err(|e| format!("--log-level {l}: {e}"))?,
        None => EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")),
    };
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    let installed = if std::env::var_os("JOURNAL_STREAM").is_some() {
        builder.event_format(Journal).try_init()
    } else {
        builder
            .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
            .with_target(false)
            .try_init()
    };
    installed.map_err(|e| format!("cannot install the logger: {e}"))
}

/// One line per event for journald: `<priority>message`.
struct Journal;

/// The syslog priority of a level (`sd-daemon(3)`: `<3>` error ... `<7>` debug).
pub fn priority(level: &Level) -> u8 {
    match *level {
        Level::ERROR => 3,
        Level::WARN => 4,
        Level::INFO => 6,
        Level::DEBUG | Level::TRACE => 7,
    }
}

impl<S, N> FormatEvent<S, N> for Journal
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        ctx: &FmtContext<'_, S, N>,
        mut writer: Writer<'_>,
        event: &Event<'_>,
    ) -> fmt::Result {
        write!(writer, "<{}>", priority(event.metadata().level()))?;
        if let Some(scope) = ctx.event_scope() {
            for span in scope.from_root() {
                if let Some(fields) = span.extensions().get::<FormattedFields<N>>()
                    && !fields.is_empty()
                {
                    write!(writer, "{}{{{fields}}}: ", span.name())?;
                }
            }
        }
        ctx.field_format().format_fields(writer.by_ref(), event)?;
        writeln!(writer)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn journald_priorities_follow_syslog() {
        assert_eq!(priority(&Level::ERROR), 3);
        assert_eq!(priority(&Level::WARN), 4);
        assert_eq!(priority(&Level::INFO), 6);
        assert_eq!(priority(&Level::DEBUG), 7);
    }

    #[test]
    fn a_bad_level_is_named() {
        let e = init(Some("sea_driver=loudest")).unwrap_err();
        assert!(e.starts_with("--log-level sea_driver=loudest"), "{e}");
    }
}
