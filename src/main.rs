fn main() -> std::process::ExitCode {
    skyhaul::cli::main()
}
