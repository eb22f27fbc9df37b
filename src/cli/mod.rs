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

/// Writes to stdout; a closed pipe (`| head`) ends the output quietly, any other write
/// error is reported, never a panic.
pub(crate) fn write_stdout(text: &str) -> deepavo::Result<()> {
    use std::io::Write;
    let mut stdout = std::io::stdout().lock();
    match stdout.write_all(text.as_bytes()).and_then(|()| stdout.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(deepavo::Error::io("<stdout>", e)),
        _ => Ok(()),
    }
}
