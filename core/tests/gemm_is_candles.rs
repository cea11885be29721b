//! The direct `gemm` dependency of maxent-core exists only to switch on gemm's AVX-512 kernels
//! (`x86-v4`) in the gemm that candle multiplies with. That works only while both resolve to
//! the same crate: were candle to move to another gemm version, Cargo would build two, ours
//! would get the feature, candle's would not, and the AVX-512 kernels would silently be lost.
//! This reads the workspace's Cargo.lock and fails if there is more than one `gemm`, or if
//! candle-core or maxent-core stop depending on that one.

use std::collections::HashMap;

/// `[[package]]` entries of a Cargo.lock: name → (versions, dependency lists).
fn packages(lock: &str) -> HashMap<String, Vec<(String, Vec<String>)>> {
    let mut out: HashMap<String, Vec<(String, Vec<String>)>> = HashMap::new();
    for block in lock.split("[[package]]").skip(1) {
        let field = |key: &str| {
            block.lines().find_map(|l| {
                l.strip_prefix(&format!("{key} = \""))
                    .and_then(|r| r.strip_suffix('"'))
                    .map(str::to_string)
            })
        };
        let (Some(name), Some(version)) = (field("name"), field("version")) else {
            continue;
        };
        let deps: Vec<String> = match block.find("dependencies = [") {
            Some(i) => block[i..]
                .lines()
                .skip(1)
                .take_while(|l| !l.starts_with(']'))
                .map(|l| l.trim().trim_matches(|c| c == '"' || c == ',').to_string())
                .collect(),
            None => Vec::new(),
        };
        out.entry(name).or_default().push((version, deps));
    }
    out
}

#[test]
fn there_is_one_gemm_and_candle_and_we_share_it() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../Cargo.lock");
    let lock = std::fs::read_to_string(path).expect("the workspace's Cargo.lock");
    let pkgs = packages(&lock);
    let gemm = pkgs.get("gemm").expect("gemm is in the lock file");
    assert_eq!(
        gemm.len(),
        1,
        "two gemm versions ({:?}): candle's would lose the x86-v4 (AVX-512) feature that \
         core/Cargo.toml enables on ours; move core's gemm to candle's version",
        gemm.iter().map(|g| &g.0).collect::<Vec<_>>()
    );
    // With one version, Cargo.lock names it without a version in dependency lists.
    for user in ["candle-core", "maxent-core"] {
        let entries = pkgs
            .get(user)
            .unwrap_or_else(|| panic!("{user} is in the lock file"));
        for (v, deps) in entries {
            assert!(
                deps.iter().any(|d| d == "gemm"),
                "{user} {v} does not depend on the one gemm: {deps:?}"
            );
        }
    }
}

#[test]
fn the_parser_sees_a_second_version() {
    let lock = "[[package]]\nname = \"gemm\"\nversion = \"0.17.1\"\n\n[[package]]\nname = \
                \"gemm\"\nversion = \"0.19.0\"\ndependencies = [\n \"gemm-common\",\n]\n";
    let p = packages(lock);
    assert_eq!(p["gemm"].len(), 2);
    assert_eq!(p["gemm"][1].1, vec!["gemm-common".to_string()]);
}
