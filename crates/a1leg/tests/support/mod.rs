//! What the socket tests share: the log lines the daemon's servers write from their own
//! threads.

use std::io::Write;
use std::sync::{Arc, Mutex, OnceLock, PoisonError};

/// Everything logged in this test binary from the first call on (all tests: callers look for
/// their own lines).
pub fn captured_logs() -> Arc<Mutex<Vec<u8>>> {
    struct Sink(Arc<Mutex<Vec<u8>>>);
    impl Write for Sink {
        fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
            let mut buf = self.0.lock().unwrap_or_else(PoisonError::into_inner);
            buf.extend_from_slice(bytes);
            Ok(bytes.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }
    static LOGS: OnceLock<Arc<Mutex<Vec<u8>>>> = OnceLock::new();
    LOGS.get_or_init(|| {
        let logs = Arc::new(Mutex::new(Vec::new()));
        let sink = logs.clone();
        let subscriber = tracing_subscriber::fmt()
            .with_ansi(false)
            .with_max_level(tracing_subscriber::filter::LevelFilter::INFO)
            .with_writer(move || Sink(sink.clone()))
            .finish();
        // The servers log from their own threads: only a global subscriber sees them.
        tracing_subscriber::util::SubscriberInitExt::init(subscriber);
        logs
    })
    .clone()
}

/// The captured lines that contain `needle`.
pub fn log_lines_with(logs: &Mutex<Vec<u8>>, needle: &str) -> Vec<String> {
    let text =
        String::from_utf8_lossy(&logs.lock().unwrap_or_else(PoisonError::into_inner)).into_owned();
    text.lines()
        .filter(|l| l.contains(needle))
        .map(str::to_string)
        .collect()
}
