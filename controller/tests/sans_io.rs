//! The controller library is sans-IO: none of its modules (everything under src/
//! except the binary's main.rs) names the async runtime, the transport, the clock,
//! sockets, files or the environment.

#[test]
fn library_sources_do_no_io() {
    let src = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let forbidden =
        ["tokio", "zenoh", "rig_node", "std::time", "Instant", "SystemTime", "std::net", "std::env", "std::thread"];
    let mut files = 0;
    for entry in std::fs::read_dir(&src).unwrap() {
        let path = entry.unwrap().path();
        if path.file_name().unwrap() == "main.rs" || path.extension().is_none_or(|e| e != "rs") {
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap();
        // config.rs reads the scenario file by design (through `params`); nothing else may.
        for word in forbidden {
            assert!(!text.contains(word), "{} mentions `{word}`", path.display());
        }
        files += 1;
    }
    assert!(files >= 5, "found only {files} library files");
}
