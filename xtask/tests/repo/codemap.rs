//! ARCHITECTURE.md's codemap names every source file: each `*.rs` under `crates/*/src`,
//! `xtask/src` and `tests/src` appears, as its path below `src/` in backticks (`infer/plan.rs`),
//! in the codemap paragraph of its crate (the one starting `**`crates/NAME`**`, `**`xtask`**`
//! or `**`tests`**`). A new file without a line in the codemap fails here.

use std::collections::BTreeSet;

use crate::{root, sources};

/// The codemap paragraph of each crate: the text from its `**`NAME`**` opening to the next
/// bold opening, by crate directory (`crates/mmntp-nn`, `xtask`, `tests`).
fn paragraphs(architecture: &str) -> Vec<(String, String)> {
    let codemap = architecture
        .split("## Codemap")
        .nth(1)
        .expect("ARCHITECTURE.md has a Codemap section");
    let codemap = codemap.split("\n## ").next().unwrap_or(codemap);
    let mut out: Vec<(String, String)> = Vec::new();
    for piece in codemap.split("**`").skip(1) {
        let Some((name, rest)) = piece.split_once("`**") else {
            continue;
        };
        out.push((name.to_string(), rest.to_string()));
    }
    out
}

/// Backticked spans of `text`.
fn named(text: &str) -> BTreeSet<String> {
    text.split('`')
        .skip(1)
        .step_by(2)
        .map(|s| s.trim().to_string())
        .collect()
}

#[test]
fn every_source_file_is_named_in_the_codemap() {
    let root = root();
    let architecture =
        std::fs::read_to_string(root.join("ARCHITECTURE.md")).expect("ARCHITECTURE.md");
    let paragraphs = paragraphs(&architecture);
    let mut crates: Vec<String> = std::fs::read_dir(root.join("crates"))
        .expect("crates/")
        .map(|e| e.unwrap().path())
        .filter(|p| p.join("src").is_dir())
        .map(|p| format!("crates/{}", p.file_name().unwrap().to_string_lossy()))
        .collect();
    crates.sort();
    crates.extend(["xtask".to_string(), "tests".to_string()]);
    let mut missing = Vec::new();
    for krate in &crates {
        let mut files = Vec::new();
        sources(&root.join(krate).join("src"), "", &mut files);
        let names: BTreeSet<String> = paragraphs
            .iter()
            .filter(|(name, _)| name == krate)
            .flat_map(|(_, text)| named(text))
            .collect();
        if names.is_empty() {
            missing.push(format!(
                "{krate}: no codemap paragraph starting **`{krate}`**"
            ));
            continue;
        }
        for file in files {
            if !names.contains(&file) {
                missing.push(format!("{krate}/src/{file}"));
            }
        }
    }
    assert!(
        missing.is_empty(),
        "ARCHITECTURE.md's codemap does not name (in backticks, path below src/, in its \
         crate's paragraph):\n  {}",
        missing.join("\n  ")
    );
}

#[test]
fn the_checker_sees_a_missing_name() {
    let text = "## Codemap\n\n**`crates/a`**: `lib.rs`, `x/mod.rs`.\n\n**`xtask`**: `main.rs`.\n\n## Invariants\n`y.rs`";
    let p = paragraphs(text);
    assert_eq!(p.len(), 2);
    let a = named(&p[0].1);
    assert!(a.contains("lib.rs") && a.contains("x/mod.rs"));
    assert!(
        !a.contains("main.rs"),
        "one crate's names do not count for another"
    );
    assert!(
        !named(&p[1].1).contains("y.rs"),
        "text after the codemap is not read"
    );
}
