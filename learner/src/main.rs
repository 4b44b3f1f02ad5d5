use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = learner::cli::Cli::parse();
    match learner::cli::run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
