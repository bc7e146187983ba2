//! The `multigrasp` binary: everything lives in the library's `cli` module.

#[global_allocator]
static ALLOC: multigrasp::bench::alloc::CountingAlloc = multigrasp::bench::alloc::CountingAlloc;

fn main() -> std::process::ExitCode {
    multigrasp::cli::main()
}
