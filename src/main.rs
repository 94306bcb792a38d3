fn main() -> std::process::ExitCode {
    grasphoi::cli::main()
}
