//! The `multigrasp` binary: everything lives in the library's `cli` module. It uses the
//! system allocator; `multigrasp-counting` is the same command with the counting allocator
//! of `bench kinematics`'s allocation figure.

fn main() -> std::process::ExitCode {
    multigrasp::cli::main()
}
