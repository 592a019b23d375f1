//! Every file the crates and tools write goes through `mmntp-io` (atomic, never over a link,
//! a device or an input): outside `crates/mmntp-io`, no non-test source opens a file for
//! writing by itself, except the places listed in `ALLOWED` with the reason. A new
//! `fs::write` or `File::create` fails here until it goes through `mmntp_io` or is listed.

use crate::{root, sources};

/// What writes a file without `mmntp-io`.
const WRITERS: [&str; 5] = [
    "File::create(",
    "fs::write(",
    "OpenOptions::new(",
    "File::options(",
    "fs::copy(",
];

/// `(file, the number of such calls in its non-test code, why it may)`.
const ALLOWED: [(&str, usize, &str); 4] = [
    (
        "crates/mmntp-data/src/dataset/format.rs",
        1,
        "meta.json inside the temporary directory of an mmntp_io::OutputDir, committed whole",
    ),
    (
        "crates/mmntp-data/src/dataset/mod.rs",
        1,
        "a split file inside the temporary directory of an mmntp_io::OutputDir",
    ),
    (
        "tests/src/lib.rs",
        4,
        "the fuzzer's mutated inputs in its own temporary directory, and the findings it keeps",
    ),
    (
        "xtask/src/python.rs",
        1,
        "a .pth file in the test virtualenv that xtask itself creates",
    ),
];

#[test]
fn a_call_is_counted_only_as_a_path_of_its_own() {
    let code =
        "std::fs::write(a); mmntp_io::OutputFile::create(b); File::create(c); my_fs::write(d)";
    assert_eq!(calls_of(code, "fs::write("), 1);
    assert_eq!(calls_of(code, "File::create("), 1);
}

/// The lines of `text` before its `#[cfg(test)]` module (the tests write fixtures freely).
fn non_test_code(text: &str) -> &str {
    text.find("#[cfg(test)]").map_or(text, |i| &text[..i])
}

/// How often `call` stands in `code` as a path of its own (`File::create(`, not
/// `OutputFile::create(`).
fn calls_of(code: &str, call: &str) -> usize {
    code.match_indices(call)
        .filter(|&(i, _)| {
            !code[..i]
                .chars()
                .next_back()
                .is_some_and(|c| c.is_alphanumeric() || c == '_')
        })
        .count()
}

#[test]
fn every_writer_goes_through_mmntp_io() {
    let root = root();
    let mut dirs: Vec<String> = std::fs::read_dir(root.join("crates"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|name| name != "mmntp-io")
        .map(|name| format!("crates/{name}/src"))
        .collect();
    dirs.extend(["xtask/src".to_string(), "tests/src".to_string()]);
    dirs.sort();
    let mut found = Vec::new();
    for dir in &dirs {
        let mut files = Vec::new();
        sources(&root.join(dir), "", &mut files);
        assert!(!files.is_empty(), "{dir} has no sources");
        for file in files {
            let path = format!("{dir}/{file}");
            let text = std::fs::read_to_string(root.join(&path)).unwrap();
            let code = non_test_code(&text);
            let calls: usize = WRITERS.iter().map(|w| calls_of(code, w)).sum();
            if calls > 0 {
                found.push((path, calls));
            }
        }
    }
    let allowed: Vec<(String, usize)> = ALLOWED
        .iter()
        .map(|&(path, calls, _)| (path.to_string(), calls))
        .collect();
    assert_eq!(
        found, allowed,
        "files writing without mmntp-io (path, calls) against the allowed list: write through \
         mmntp_io::write_file / OutputFile / OutputDir, or list the file with its reason"
    );
}
