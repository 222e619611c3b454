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
        for path in rust_files(&src) {
            let text = std::fs::read_to_string(&path).unwrap();
            // Unit tests may read the shipped files.
            let code = text.split("#[cfg(test)]").next().unwrap_or_default();
            for word in forbidden {
                assert!(!code.contains(word), "{} uses `{word}`", path.display());
            }
            files += 1;
        }
        assert!(!src.join("main.rs").exists() && !src.join("bin").exists(), "{lib} has a binary again");
    }
    assert!(files >= 20, "found only {files} library files");
}

/// Every `.rs` file under `dir`, at any depth.
fn rust_files(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut files = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "rs") {
                files.push(path);
            }
        }
    }
    files
}

/// The launcher's modules (`src/`, by path: `run/launch`, `record`, `batch/matrix`…)
/// and, for each, the modules its code names through `crate::` paths (a path names
/// its longest prefix that is a module), its own unit tests left out.
fn launcher_imports() -> std::collections::BTreeMap<String, std::collections::BTreeSet<String>> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let files: Vec<(String, std::path::PathBuf)> = rust_files(&src)
        .into_iter()
        .map(|path| {
            let rel = path.strip_prefix(&src).unwrap().with_extension("");
            (rel.to_string_lossy().trim_end_matches("/mod").to_owned(), path)
        })
        .collect();
    let modules: std::collections::BTreeSet<String> = files.iter().map(|(m, _)| m.clone()).collect();
    let mut graph = std::collections::BTreeMap::new();
    for (module, path) in &files {
        let text = std::fs::read_to_string(path).unwrap();
        let code = text.split("#[cfg(test)]").next().unwrap_or_default();
        let mut uses = std::collections::BTreeSet::new();
        // `crate::a::b::c` and `crate::a::{b, c}`: the segments after `crate::`.
        for (i, _) in code.match_indices("crate::") {
            let rest = &code[i + "crate::".len()..];
            let end = rest
                .find(|c: char| !(c.is_alphanumeric() || c == '_' || c == ':' || c == '{' || c == ',' || c == ' '))
                .unwrap_or(rest.len());
            let path = &rest[..end];
            let (head, group) = match path.find('{') {
                Some(b) => (&path[..b], path[b + 1..].split(',').map(str::trim).collect::<Vec<_>>()),
                None => (path, vec![""]),
            };
            for tail in group {
                let full = format!("{head}{tail}").trim_end_matches(':').replace("::", "/");
                let mut candidate = full.as_str();
                loop {
                    if modules.contains(candidate) {
                        if candidate != module {
                            uses.insert(candidate.to_owned());
                        }
                        break;
                    }
                    match candidate.rfind('/') {
                        Some(k) => candidate = &candidate[..k],
                        None => break,
                    }
                }
            }
        }
        graph.insert(module.clone(), uses);
    }
    assert!(graph.len() >= 20 && graph.contains_key("run/launch") && graph.contains_key("batch/matrix"), "{graph:?}");
    graph
}

#[test]
fn the_launcher_s_rooms_import_downwards_and_in_no_circle() {
    let graph = launcher_imports();
    // The scan sees imports: the command functions use every room.
    for room in ["run", "record", "batch"] {
        assert!(
            graph["commands"].iter().any(|m| m.starts_with(room)),
            "commands uses no {room}: {:?}",
            graph["commands"]
        );
    }
    // What each room may not name: the rooms above it and the command line.
    let forbidden = [
        ("record", ["run", "batch", "cli", "commands"].as_slice()),
        ("run", &["batch", "cli", "commands"]),
        ("batch", &["cli", "commands"]),
    ];
    for (module, uses) in &graph {
        for (room, above) in forbidden {
            if module == room || module.starts_with(&format!("{room}/")) {
                for u in uses {
                    assert!(!above.iter().any(|a| u == a || u.starts_with(&format!("{a}/"))), "{module} imports {u}");
                }
            }
        }
    }
    // No circle: a depth-first walk never meets a module still on its path.
    fn walk<'a>(
        m: &'a str,
        graph: &'a std::collections::BTreeMap<String, std::collections::BTreeSet<String>>,
        path: &mut Vec<&'a str>,
        done: &mut std::collections::BTreeSet<&'a str>,
    ) {
        if done.contains(m) {
            return;
        }
        if let Some(at) = path.iter().position(|p| *p == m) {
            panic!("import circle: {} -> {m}", path[at..].join(" -> "));
        }
        path.push(m);
        for u in graph.get(m).into_iter().flatten() {
            walk(u, graph, path, done);
        }
        path.pop();
        done.insert(m);
    }
    let mut done = std::collections::BTreeSet::new();
    for m in graph.keys() {
        walk(m, &graph, &mut Vec::new(), &mut done);
    }
}
