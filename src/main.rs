fn main() -> std::process::ExitCode {
    softcut::cli::main()
}
