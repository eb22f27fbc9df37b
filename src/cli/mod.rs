/// `println!` through `write_stdout`: `outln!(...)?` in any CLI function returning Result.
macro_rules! outln {
    () => {
        $crate::cli::write_stdout("\n")
    };
    ($($arg:tt)*) => {
        $crate::cli::write_stdout(&format!("{}\n", format_args!($($arg)*)))
    };
}

pub mod bench;
pub mod demo;
pub mod eval;
pub mod features;
pub mod flow;
pub mod gpu;
pub mod pose;
pub mod run;
pub mod synth;

/// Set when a command's data output is stdout (`--out /dev/stdout`): its text then goes
/// to stderr, so the data stays whole.
static TEXT_TO_STDERR: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Sends the command's text to stderr when any of `outputs` is this process's stdout.
pub(crate) fn keep_stdout_for_data<'a>(outputs: impl IntoIterator<Item = &'a std::path::Path>) {
    if outputs.into_iter().any(deepavo::io::is_stdout) {
        TEXT_TO_STDERR.store(true, std::sync::atomic::Ordering::Relaxed);
    }
}

/// Writes to stdout (stderr after `keep_stdout_for_data`); a closed pipe (`| head`) ends
/// the output quietly, any other write error is reported, never a panic.
pub(crate) fn write_stdout(text: &str) -> deepavo::Result<()> {
    use std::io::Write;
    if TEXT_TO_STDERR.load(std::sync::atomic::Ordering::Relaxed) {
        let mut stderr = std::io::stderr().lock();
        return stderr.write_all(text.as_bytes()).map_err(|e| deepavo::Error::io("<stderr>", e));
    }
    let mut stdout = std::io::stdout().lock();
    match stdout.write_all(text.as_bytes()).and_then(|()| stdout.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(deepavo::Error::io("<stdout>", e)),
        _ => Ok(()),
    }
}
