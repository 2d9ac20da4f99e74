//! The `furuta` command line: see `furuta --help`.

fn main() {
    std::process::exit(furuta::cli::main());
}
