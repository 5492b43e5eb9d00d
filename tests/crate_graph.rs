//! The crate graph docs/ARCHITECTURE.md draws, checked against `cargo metadata`: no learner crate
//! (engine, cpg, mlp) reaches the simulator or the body model through a normal dependency, drivers
//! depend on hal alone, hal depends on no other softgrasp crate, and the Foxglove views (`viz`, which
//! draw the arm with the body model and place the camera by a display-only fit) reach nothing that
//! controls the arm: only the binary depends on them.

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

/// Each workspace crate's softgrasp dependencies of `kind` (None: normal ones).
fn workspace_graph() -> BTreeMap<String, Vec<(String, Option<String>)>> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args(["metadata", "--format-version", "1", "--no-deps", "--offline"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo metadata runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let meta: serde_json::Value = serde_json::from_slice(&out.stdout).expect("cargo metadata's JSON");
    let mut graph = BTreeMap::new();
    for p in meta["packages"].as_array().expect("packages") {
        let name = p["name"].as_str().expect("name").to_string();
        let deps = p["dependencies"]
            .as_array()
            .expect("dependencies")
            .iter()
            .filter_map(|d| {
                let n = d["name"].as_str()?;
                n.starts_with("softgrasp")
                    .then(|| (n.to_string(), d["kind"].as_str().map(str::to_string)))
            })
            .collect();
        graph.insert(name, deps);
    }
    graph
}

/// Every crate `root` reaches through normal dependencies.
fn reachable(graph: &BTreeMap<String, Vec<(String, Option<String>)>>, root: &str) -> BTreeSet<String> {
    let mut seen = BTreeSet::new();
    let mut todo = vec![root.to_string()];
    while let Some(c) = todo.pop() {
        for (d, kind) in graph.get(&c).into_iter().flatten() {
            if kind.is_none() && seen.insert(d.clone()) {
                todo.push(d.clone());
            }
        }
    }
    seen
}

#[test]
fn learners_never_reach_the_simulator_and_drivers_know_only_hal() {
    let g = workspace_graph();
    for learner in ["softgrasp-engine", "softgrasp-cpg", "softgrasp-mlp"] {
        let r = reachable(&g, learner);
        assert!(
            !r.contains("softgrasp-sim"),
            "{learner} reaches the simulator: {r:?}"
        );
        assert!(!r.contains(learner), "{learner} depends on itself: {r:?}");
    }
    // The engine's only route to the body model is the safety decorators (they refuse, never hand out
    // poses): no direct dependency.
    let engine_direct: Vec<_> = g["softgrasp-engine"]
        .iter()
        .filter(|(_, k)| k.is_none())
        .map(|(d, _)| d.as_str())
        .collect();
    assert!(!engine_direct.contains(&"softgrasp-body"), "{engine_direct:?}");
    for driver in ["softgrasp-nao", "softgrasp-camera", "softgrasp-tactile"] {
        let r = reachable(&g, driver);
        assert_eq!(
            r,
            BTreeSet::from(["softgrasp-hal".to_string()]),
            "{driver} must depend on hal alone"
        );
    }
    assert!(reachable(&g, "softgrasp-hal").is_empty());
    for (crate_name, _) in g.iter().filter(|(c, _)| c.as_str() != "softgrasp") {
        let r = reachable(&g, crate_name);
        assert!(
            !r.contains("softgrasp-viz"),
            "{crate_name} reaches the display-only viz crate: {r:?}"
        );
    }
    assert!(
        g["softgrasp"]
            .iter()
            .any(|(d, k)| d == "softgrasp-viz" && k.is_none()),
        "the binary draws sessions and the live server with softgrasp-viz"
    );
}
