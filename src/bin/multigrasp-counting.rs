//! `multigrasp-counting`: the `multigrasp` command with the counting global allocator
//! installed, for the allocation figure of `bench kinematics`. The production binary does
//! not count (no per-allocation bookkeeping in every parallel run).

#[global_allocator]
static ALLOC: multigrasp::bench::alloc::CountingAlloc = multigrasp::bench::alloc::CountingAlloc;

fn main() -> std::process::ExitCode {
    multigrasp::cli::main()
}
