//! The `multigrasp` binary: everything lives in the library's `cli` module.

fn main() -> std::process::ExitCode {
    multigrasp::cli::main()
}
