//! A node's Zenoh runtime: the rig's default (every pool on one worker) when the
//! environment has no ZENOH_RUNTIME, the user's when it has one. Its own test binary:
//! it changes the process's environment.

#[test]
fn a_node_takes_the_rigs_zenoh_runtime_unless_zenoh_runtime_is_set() {
    std::env::remove_var("ZENOH_RUNTIME");
    rig_node::default_zenoh_runtime();
    assert_eq!(std::env::var("ZENOH_RUNTIME").unwrap(), rig_node::ZENOH_RUNTIME_DEFAULT);
    // Zenoh itself must read it as a runtime configuration: a session opens with it.
    let rt = tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap();
    rt.block_on(async {
        let mut c = zenoh::Config::default();
        c.insert_json5("scouting/multicast/enabled", "false").unwrap();
        c.insert_json5("listen/endpoints", "[]").unwrap();
        let s = zenoh::open(c).await.unwrap();
        s.close().await.unwrap();
    });
    let mine = "(app: (worker_threads: 2))";
    std::env::set_var("ZENOH_RUNTIME", mine);
    rig_node::default_zenoh_runtime();
    assert_eq!(std::env::var("ZENOH_RUNTIME").unwrap(), mine, "the user's setting wins");
}
