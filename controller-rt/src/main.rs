fn main() {
    eprintln!("controller-rt: not built yet");
    std::process::exit(2);
}
