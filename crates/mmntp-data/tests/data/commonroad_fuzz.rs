//! Corrupted CommonRoad XML gives an error or a recording, never a panic (mutations of the
//! real 2018b scenario; skipped when `../shared/data` is absent).

use std::path::Path;

use mmntp_data::read_commonroad;
use proptest::prelude::*;

const TOKENS: [&str; 10] = [
    "NaN",
    "-",
    "1e400",
    "",
    "<",
    "</x>",
    "<point>",
    "99999999999999999999",
    "0.0",
    "\"1\"",
];

fn scenario() -> Option<String> {
    let p = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/real/commonroad_ngsim_us101/USA_US101-32_1_T-1.xml"
    ));
    std::fs::read_to_string(p).ok()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn corrupted_scenarios_never_panic(edits in prop::collection::vec((0usize..1_000_000, 0usize..16, 0usize..10), 1..4)) {
        let Some(mut text) = scenario() else {
            println!("skipping: ../shared/data is absent");
            return Ok(());
        };
        for (at, len, token) in edits {
            let start = at % text.len();
            let end = (start + len).min(text.len());
            if text.is_char_boundary(start) && text.is_char_boundary(end) {
                text.replace_range(start..end, TOKENS[token]);
            }
        }
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("s.xml");
        std::fs::write(&p, &text).unwrap();
        let _ = read_commonroad(&p);
    }
}
