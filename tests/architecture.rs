//! The layering the rig relies on: the sans-IO libraries (controller, plant-sim,
//! can-bridge, ros2-bridge, and the proto, params and kinematics crates under them) cannot do I/O,
//! because nothing that could is among their dependencies, and their sources use no
//! part of `std` that reaches the clock, files, sockets, threads or the environment.
//! The binaries that do the I/O live in rig-node.

use std::path::Path;
use std::process::Command;

const LIBRARIES: [&str; 7] = ["controller", "plant-sim", "can-bridge", "ros2-bridge", "proto", "params", "kinematics"];
/// Crates that do I/O: the async runtime, the transport, the CAN sockets, the rig's
/// own runtime plumbing.
const IO_CRATES: [&str; 4] = ["tokio", "zenoh", "socketcan", "rig-node"];

/// The names of `package`'s normal (not dev, not build) dependencies, transitively,
/// as `cargo tree -e normal` lists them.
fn normal_dependencies(package: &str) -> Vec<String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_owned());
    let out = Command::new(cargo)
        .args(["tree", "--locked", "-e", "normal", "--prefix", "none", "--format", "{p}", "-p", package])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("running cargo tree");
    assert!(out.status.success(), "cargo tree -p {package}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8(out.stdout)
        .expect("cargo tree prints UTF-8")
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .map(str::to_owned)
        .collect()
}

#[test]
fn sans_io_libraries_depend_on_no_runtime_transport_or_socket() {
    for lib in LIBRARIES {
        let deps = normal_dependencies(lib);
        assert_eq!(deps.first().map(String::as_str), Some(lib), "cargo tree did not list {lib}: {deps:?}");
        for io in IO_CRATES {
            assert!(!deps.iter().any(|d| d == io), "{lib} depends on {io} (cargo tree -p {lib} -e normal -i {io})");
        }
    }
}

#[test]
fn the_dependency_check_sees_io_crates_where_they_are() {
    // The same listing for the crate that runs the processes names every I/O crate, so
    // the check above would notice one coming back.
    let deps = normal_dependencies("rig-node");
    for io in IO_CRATES.iter().filter(|&&c| c != "rig-node") {
        assert!(deps.iter().any(|d| d == io), "rig-node's dependencies lack {io}: {deps:?}");
    }
    assert!(deps.iter().any(|d| d == "controller") && deps.iter().any(|d| d == "can-bridge"));
}

#[test]
fn sans_io_library_sources_use_no_clock_files_sockets_or_environment() {
    let forbidden = ["std::fs", "std::net", "std::env", "std::thread", "std::process", "Instant", "SystemTime"];
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut files = 0;
    for lib in LIBRARIES {
        let src = root.join(lib).join("src");
        let mut stack = vec![src.clone()];
        while let Some(dir) = stack.pop() {
            for entry in std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
                let path = entry.unwrap().path();
                if path.is_dir() {
                    stack.push(path);
                    continue;
                }
                if path.extension().is_none_or(|e| e != "rs") {
                    continue;
                }
                let text = std::fs::read_to_string(&path).unwrap();
                // Unit tests may read the shipped files.
                let code = text.split("#[cfg(test)]").next().unwrap_or_default();
                for word in forbidden {
                    assert!(!code.contains(word), "{} uses `{word}`", path.display());
                }
                files += 1;
            }
        }
        assert!(!src.join("main.rs").exists() && !src.join("bin").exists(), "{lib} has a binary again");
    }
    assert!(files >= 20, "found only {files} library files");
}
