//! The layer guard: every path to another module in `src/` must point down the one layer list of
//! `docs/design.md` (read from the doc, so the doc and this test cannot drift). The library's
//! modules are checked by their `crate::…` paths (grouped `use crate::{a, b}` included), the
//! binary's `src/cli/` by its `nxtbal::…` paths; `src/lib.rs`'s map must list the same order.

use std::collections::BTreeSet;
use std::path::Path;

/// Edges that still point up, each with the reason and who closes it. Keep this list short.
const ALLOWED_UPWARD: &[(&str, &str)] = &[];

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

/// The first path segment of each path that `code[from..]` names after a `root::`: one for
/// `root::a::b`, one per item for a group `root::{a::x, b, c::{d, e}}`.
fn first_segments(code: &str) -> Vec<String> {
    let ident = |s: &str| -> String {
        s.chars()
            .take_while(|c| c.is_ascii_alphanumeric() || *c == '_')
            .collect()
    };
    let rest = code.trim_start();
    if let Some(group) = rest.strip_prefix('{') {
        // The top-level items of the group, split at commas outside nested braces.
        let mut out = Vec::new();
        let (mut depth, mut start) = (0usize, 0usize);
        for (i, c) in group.char_indices() {
            match c {
                '{' => depth += 1,
                '}' if depth == 0 => {
                    out.push(ident(group[start..i].trim_start()));
                    break;
                }
                '}' => depth -= 1,
                ',' if depth == 0 => {
                    out.push(ident(group[start..i].trim_start()));
                    start = i + 1;
                }
                _ => {}
            }
        }
        out.retain(|s| !s.is_empty());
        out
    } else {
        vec![ident(rest)]
    }
}

/// `(from, to, file:line)` for every `root::<to>` path outside comments in `files`, as module
/// `from`. A group may span lines: the text from `root::{` to its closing brace is read whole.
fn edges_in(
    files: &[std::path::PathBuf],
    module: &str,
    root: &str,
) -> Vec<(String, String, String)> {
    let mut out = Vec::new();
    let needle = format!("{root}::");
    for file in files {
        let text = std::fs::read_to_string(file).unwrap();
        let code: Vec<&str> = text
            .lines()
            .map(|line| line.split("//").next().unwrap_or(""))
            .collect();
        for (n, line) in code.iter().enumerate() {
            for (i, _) in line.match_indices(&needle) {
                // Not the tail of a longer name (`my_crate::`).
                let before = line[..i].chars().next_back();
                if before.is_some_and(|c| c.is_ascii_alphanumeric() || c == '_') {
                    continue;
                }
                let joined = std::iter::once(&line[i + needle.len()..])
                    .chain(code[n + 1..].iter().take(40).copied())
                    .collect::<Vec<_>>()
                    .join(" ");
                for target in first_segments(&joined) {
                    if target != module && target != "self" && target != "super" {
                        let at = format!("{}:{}", file.display(), n + 1);
                        out.push((module.to_string(), target, at));
                    }
                }
            }
        }
    }
    out
}

/// The library module `module`'s edges: its folder or its single file.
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
    edges_in(&files, module, "crate")
}

#[test]
fn module_dependencies_point_down_the_layer_list() {
    let layers = layers_from_design_doc();
    assert_eq!(
        layers.last().map(String::as_str),
        Some("cli"),
        "docs/design.md's layer list ends with the binary's `cli`"
    );
    let src = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/src"));
    let lib = std::fs::read_to_string(src.join("lib.rs")).unwrap();
    let modules: BTreeSet<String> = lib
        .lines()
        .filter_map(|l| l.trim().strip_prefix("pub mod "))
        .map(|m| m.trim_end_matches(';').to_string())
        .collect();
    let library_layers: BTreeSet<String> = layers[..layers.len() - 1].iter().cloned().collect();
    assert_eq!(
        modules, library_layers,
        "docs/design.md's layer list must name every library module of src/lib.rs"
    );
    let rank = |m: &str| layers.iter().position(|l| l == m);
    let mut all = Vec::new();
    for module in &layers[..layers.len() - 1] {
        all.extend(edges(src, module));
    }
    let mut cli_files = Vec::new();
    rust_files(&src.join("cli"), &mut cli_files);
    cli_files.push(src.join("main.rs"));
    assert!(cli_files.len() > 5, "src/cli/ holds the subcommands");
    let cli_edges = edges_in(&cli_files, "cli", "nxtbal");
    assert!(
        cli_edges.iter().any(|(_, to, _)| to == "workflows"),
        "the scanner finds the binary's uses of the library"
    );
    all.extend(cli_edges);
    let mut upward = Vec::new();
    let mut unknown = Vec::new();
    let mut allowed_seen = BTreeSet::new();
    for (from, to, at) in all {
        let (Some(a), Some(b)) = (rank(&from), rank(&to)) else {
            // The binary names only library modules; a library path's first segment that is
            // not a layer is an item of the crate root (none today) or a new, unlisted module.
            unknown.push(format!("{from} -> {to} at {at}"));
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
    assert!(
        unknown.is_empty(),
        "paths to modules the layer list does not name:\n{}",
        unknown.join("\n")
    );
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
fn lib_rs_maps_the_layers_in_the_same_order() {
    let layers = layers_from_design_doc();
    let lib = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/src/lib.rs")).unwrap();
    // The map: the crate docs' `//! - [`module`]` lines, bottom up.
    let mapped: Vec<String> = lib
        .lines()
        .filter_map(|l| l.strip_prefix("//! - [`"))
        .filter_map(|l| l.split('`').next())
        .map(str::to_string)
        .collect();
    assert_eq!(
        mapped,
        layers[..layers.len() - 1],
        "src/lib.rs's map lists the library's layers in docs/design.md's order"
    );
}

#[test]
fn the_guard_sees_an_upward_edge() {
    // The scanner finds an upward use, one inside a group spanning lines, and skips a comment.
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("io")).unwrap();
    std::fs::write(
        dir.path().join("io").join("x.rs"),
        "// crate::nxc in a comment does not count\nuse crate::workflows::run::sim;\n\
         use crate::{\n    self as me,\n    model::{a, b},\n    nxt,\n};\nlet x = my_crate::vm::y;\n",
    )
    .unwrap();
    let found = edges(dir.path(), "io");
    let targets: Vec<&str> = found.iter().map(|(_, to, _)| to.as_str()).collect();
    assert_eq!(targets, ["workflows", "model", "nxt"], "{found:?}");
    assert!(found.iter().all(|(from, _, _)| from == "io"));
}
