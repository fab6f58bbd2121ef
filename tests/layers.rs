//! The layer guard: every `crate::<module>` path in a library module of `src/` must point down
//! the layer list of `docs/design.md` (read from the doc, so the doc and this test cannot drift).

use std::collections::BTreeSet;
use std::path::Path;

/// Edges that still point up, each with the reason and who closes it. Keep this list short.
const ALLOWED_UPWARD: &[(&str, &str)] = &[(
    "config",
    "control",
    // `config` re-exports `control::program::TemplateKind` and reads its gain table; closed by
    // issue 18 item 2 (the lead), which moves `config` above the core.
)];

/// The layers, bottom up: the first backticked name of each `→`-separated part of the first
/// paragraph under `## Layers`.
fn layers_from_design_doc() -> Vec<String> {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/design.md"))
        .expect("docs/design.md");
    let section = doc
        .split("## Layers")
        .nth(1)
        .expect("docs/design.md has a ## Layers section");
    let paragraph = section
        .trim_start()
        .split("\n\n")
        .next()
        .expect("a paragraph");
    paragraph
        .split('→')
        .map(|part| {
            part.split('`')
                .nth(1)
                .unwrap_or_else(|| panic!("no `module` in {part:?}"))
                .to_string()
        })
        .collect()
}

fn rust_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// `(from, to, file:line)` for every `crate::<to>` path outside comments in module `from`.
fn edges(src: &Path, module: &str) -> Vec<(String, String, String)> {
    let mut files = Vec::new();
    let dir = src.join(module);
    if dir.is_dir() {
        rust_files(&dir, &mut files);
    }
    let single = src.join(format!("{module}.rs"));
    if single.is_file() {
        files.push(single);
    }
    let mut out = Vec::new();
    for file in files {
        let text = std::fs::read_to_string(&file).unwrap();
        for (n, line) in text.lines().enumerate() {
            let code = line.split("//").next().unwrap_or("");
            for (i, _) in code.match_indices("crate::") {
                let target: String = code[i + 7..]
                    .chars()
                    .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
                    .collect();
                if target != module && !target.is_empty() {
                    let at = format!("{}:{}", file.display(), n + 1);
                    out.push((module.to_string(), target, at));
                }
            }
        }
    }
    out
}

#[test]
fn module_dependencies_point_down_the_layer_list() {
    let layers = layers_from_design_doc();
    let src = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/src"));
    let lib = std::fs::read_to_string(src.join("lib.rs")).unwrap();
    let modules: BTreeSet<String> = lib
        .lines()
        .filter_map(|l| l.trim().strip_prefix("pub mod "))
        .map(|m| m.trim_end_matches(';').to_string())
        .collect();
    let listed: BTreeSet<String> = layers.iter().cloned().collect();
    assert_eq!(
        modules, listed,
        "docs/design.md's layer list must name every library module of src/lib.rs"
    );
    let rank = |m: &str| layers.iter().position(|l| l == m);
    let mut upward = Vec::new();
    let mut allowed_seen = BTreeSet::new();
    for module in &layers {
        for (from, to, at) in edges(src, module) {
            let (Some(a), Some(b)) = (rank(&from), rank(&to)) else {
                continue;
            };
            if b > a {
                if ALLOWED_UPWARD.contains(&(from.as_str(), to.as_str())) {
                    allowed_seen.insert((from, to));
                } else {
                    upward.push(format!("{from} -> {to} at {at}"));
                }
            }
        }
    }
    assert!(
        upward.is_empty(),
        "edges up the layer list of docs/design.md ({}):\n{}",
        layers.join(" → "),
        upward.join("\n")
    );
    // An allowed edge that no longer exists must leave the list.
    for (from, to) in ALLOWED_UPWARD {
        assert!(
            allowed_seen.contains(&(from.to_string(), to.to_string())),
            "{from} -> {to} is gone: remove it from ALLOWED_UPWARD"
        );
    }
}

#[test]
fn the_guard_sees_an_upward_edge() {
    // The scanner itself finds an upward use and skips a comment.
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("io")).unwrap();
    std::fs::write(
        dir.path().join("io").join("x.rs"),
        "// crate::nxc in a comment does not count\nuse crate::workflows::run_sim;\n",
    )
    .unwrap();
    let found = edges(dir.path(), "io");
    assert_eq!(found.len(), 1, "{found:?}");
    assert_eq!(
        (found[0].0.as_str(), found[0].1.as_str()),
        ("io", "workflows")
    );
}
