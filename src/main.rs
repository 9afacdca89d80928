//! The `rsem` binary: parse the command line, run it, map errors to exit codes.

use clap::Parser;

fn main() {
    let cli = rsem::cli::Cli::parse();
    match rsem::cli::run(cli) {
        Ok(code) => std::process::exit(code),
        Err(f) => {
            eprintln!("rsem: error: {}", f.msg);
            std::process::exit(f.code);
        }
    }
}
