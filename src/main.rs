//! The `focusreg` command line; each subcommand lives in `cli/`.

mod cli;

/// Counts heap bytes so that `bench` can report what a registration needs.
#[global_allocator]
static ALLOCATOR: focusreg::memory::CountingAllocator = focusreg::memory::CountingAllocator;

fn main() -> std::process::ExitCode {
    cli::main()
}
