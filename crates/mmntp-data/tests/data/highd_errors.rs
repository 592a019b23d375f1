//! Every kind of bad highD input gives its own error naming the file, the 1-based line and
//! the column; nothing panics. Each case copies the fixture and breaks one thing.
//!
//! Fixture line numbers: line 1 is the header; `01_tracks.csv` is ordered frame by frame,
//! four rows per frame in the track order 1, 3, 2, 4, so track 1's rows are lines 2, 6, 10
//! and 14 (frames 1..=4).

use std::fs;
use std::path::{Path, PathBuf};

use mmntp_data::highd::{read_highd_with, FrameRepair, HighdReadOptions};
use mmntp_data::{read_highd, DataError};
use rand::{Rng, SeedableRng};
use tempfile::TempDir;

fn fixture_copy() -> TempDir {
    let dir = tempfile::tempdir().unwrap();
    let src = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/highd"));
    for name in ["01_tracks.csv", "01_tracksMeta.csv", "01_recordingMeta.csv"] {
        fs::copy(src.join(name), dir.path().join(name)).unwrap();
    }
    dir
}

fn file(dir: &TempDir, name: &str) -> PathBuf {
    dir.path().join(format!("01_{name}.csv"))
}

/// Rewrites the file's lines (index 0 = line 1, the header).
fn edit(dir: &TempDir, name: &str, change: impl FnOnce(&mut Vec<String>)) {
    let path = file(dir, name);
    let mut lines: Vec<String> = fs::read_to_string(&path)
        .unwrap()
        .lines()
        .map(String::from)
        .collect();
    change(&mut lines);
    fs::write(&path, lines.join("\n") + "\n").unwrap();
}

/// Sets the cell of `column` on `line` (1-based) to `value`.
fn set_cell(dir: &TempDir, name: &str, line: usize, column: &str, value: &str) {
    edit(dir, name, |lines| {
        let col = lines[0].split(',').position(|h| h == column).unwrap();
        let mut cells: Vec<String> = lines[line - 1].split(',').map(String::from).collect();
        cells[col] = value.to_string();
        lines[line - 1] = cells.join(",");
    });
}

fn drop_column(dir: &TempDir, name: &str, column: &str) {
    edit(dir, name, |lines| {
        let col = lines[0].split(',').position(|h| h == column).unwrap();
        for line in lines.iter_mut() {
            let mut cells: Vec<&str> = line.split(',').collect();
            cells.remove(col);
            *line = cells.join(",");
        }
    });
}

fn read_err(dir: &TempDir) -> DataError {
    read_highd(dir.path(), "01").expect_err("the broken fixture must not read")
}

#[test]
fn the_untouched_copy_reads() {
    let dir = fixture_copy();
    assert_eq!(read_highd(dir.path(), "01").unwrap().rows(), 16);
}

#[test]
fn missing_columns_in_each_file() {
    for (name, column) in [
        ("tracks", "laneId"),
        ("tracks", "rightAlongsideId"),
        ("tracksMeta", "drivingDirection"),
        ("recordingMeta", "lowerLaneMarkings"),
    ] {
        let dir = fixture_copy();
        drop_column(&dir, name, column);
        match read_err(&dir) {
            DataError::MissingColumn { path, column: c } => {
                assert_eq!(path, file(&dir, name));
                assert_eq!(c, column);
            }
            other => panic!("{name}/{column}: {other:?}"),
        }
    }
}

#[test]
fn optional_descriptive_columns_may_be_missing() {
    let dir = fixture_copy();
    drop_column(&dir, "recordingMeta", "weekDay");
    drop_column(&dir, "tracks", "dhw");
    let read = read_highd_with(dir.path(), "01", HighdReadOptions::default()).unwrap();
    assert_eq!(
        read.meta.week_day, "Mon",
        "the default when the column is absent"
    );
}

#[test]
fn truncated_row_names_its_line_and_both_counts() {
    let dir = fixture_copy();
    edit(&dir, "tracks", |lines| {
        let cut = lines[4].rfind(',').unwrap();
        lines[4].truncate(cut);
    });
    match read_err(&dir) {
        DataError::TruncatedRow {
            path,
            row,
            expected,
            found,
            ..
        } => {
            assert_eq!(path, file(&dir, "tracks"));
            assert_eq!((row, expected, found), (5, 25, 24));
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn non_numeric_cells() {
    for (name, line, column, value) in [
        ("tracks", 3, "x", "abc"),
        ("tracks", 9, "precedingId", "1.5"),
        ("tracksMeta", 4, "width", "wide"),
        ("recordingMeta", 2, "frameRate", ""),
    ] {
        let dir = fixture_copy();
        set_cell(&dir, name, line, column, value);
        match read_err(&dir) {
            DataError::InvalidNumber {
                path,
                row,
                column: c,
                value: v,
                ..
            } => {
                assert_eq!(path, file(&dir, name));
                assert_eq!((row, c.as_str(), v.as_str()), (line, column, value));
            }
            other => panic!("{name}/{column}: {other:?}"),
        }
    }
}

#[test]
fn bad_lane_marking_list() {
    let dir = fixture_copy();
    set_cell(&dir, "recordingMeta", 2, "upperLaneMarkings", "8.5;x;16.5");
    match read_err(&dir) {
        DataError::InvalidNumber {
            row, column, value, ..
        } => {
            assert_eq!(
                (row, column.as_str(), value.as_str()),
                (2, "upperLaneMarkings", "x")
            );
        }
        other => panic!("{other:?}"),
    }
    let dir = fixture_copy();
    set_cell(&dir, "recordingMeta", 2, "lowerLaneMarkings", "21;29;25");
    assert!(
        matches!(read_err(&dir), DataError::InvalidValue { row: 2, ref column, .. } if column == "lowerLaneMarkings")
    );
}

#[test]
fn nan_and_infinite_cells() {
    for (name, line, column, value) in [
        ("tracks", 4, "y", "NaN"),
        ("tracks", 17, "xVelocity", "inf"),
        ("tracks", 2, "frame", "-inf"),
        ("tracksMeta", 2, "height", "nan"),
    ] {
        let dir = fixture_copy();
        set_cell(&dir, name, line, column, value);
        match read_err(&dir) {
            DataError::NonFinite {
                path,
                row,
                column: c,
                value: v,
            } => {
                assert_eq!(path, file(&dir, name));
                assert_eq!((row, c.as_str(), v.as_str()), (line, column, value));
            }
            other => panic!("{name}/{column}: {other:?}"),
        }
    }
}

#[test]
fn empty_file_and_header_only() {
    for name in ["tracks", "tracksMeta", "recordingMeta"] {
        for header_only in [false, true] {
            let dir = fixture_copy();
            edit(&dir, name, |lines| lines.truncate(usize::from(header_only)));
            if !header_only {
                fs::write(file(&dir, name), "").unwrap();
            }
            match read_err(&dir) {
                DataError::Empty { path } => assert_eq!(path, file(&dir, name)),
                other => panic!("{name} header_only={header_only}: {other:?}"),
            }
        }
    }
}

#[test]
fn missing_file_is_an_io_error_naming_it() {
    let dir = fixture_copy();
    fs::remove_file(file(&dir, "tracksMeta")).unwrap();
    match read_err(&dir) {
        DataError::Io { path, source } => {
            assert_eq!(path, file(&dir, "tracksMeta"));
            assert_eq!(source.kind(), std::io::ErrorKind::NotFound);
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn rows_for_a_track_missing_from_tracks_meta() {
    let dir = fixture_copy();
    set_cell(&dir, "tracks", 6, "id", "99");
    match read_err(&dir) {
        DataError::UnknownTrack {
            path,
            row,
            column,
            id,
            meta,
        } => {
            assert_eq!(path, file(&dir, "tracks"));
            assert_eq!((row, column.as_str(), id), (6, "id", 99));
            assert_eq!(meta, file(&dir, "tracksMeta"));
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn frames_out_of_order_are_an_error_unless_repair_is_asked() {
    let dir = fixture_copy();
    // Swap track 1's frames 1 (line 2) and 2 (line 6): line 6 then holds frame 1 after 2.
    edit(&dir, "tracks", |lines| lines.swap(1, 5));
    match read_err(&dir) {
        DataError::FrameOrder {
            path,
            row,
            column,
            id,
            frame,
            previous,
        } => {
            assert_eq!(path, file(&dir, "tracks"));
            assert_eq!(
                (row, column.as_str(), id, frame, previous),
                (6, "frame", 1, 1, 2)
            );
        }
        other => panic!("{other:?}"),
    }
    let options = HighdReadOptions {
        frame_repair: FrameRepair::SortAndFill,
    };
    let repaired = read_highd_with(dir.path(), "01", options).unwrap();
    assert_eq!(repaired.repairs.rows_out_of_order, 1);
    assert_eq!(repaired.repairs.tracks_repaired, 1);
    assert_eq!(repaired.repairs.frames_interpolated, 0);
    let clean = read_highd(fixture_copy().path(), "01").unwrap();
    assert_eq!(
        repaired.recording, clean,
        "sorting restores the original track"
    );
}

#[test]
fn frame_gaps_are_an_error_unless_repair_is_asked() {
    let dir = fixture_copy();
    // Drop track 1's frame 3 (line 10); its frame 4 moves up to line 13.
    edit(&dir, "tracks", |lines| {
        lines.remove(9);
    });
    match read_err(&dir) {
        DataError::FrameGap {
            row,
            column,
            id,
            frame,
            previous,
            ..
        } => {
            assert_eq!(
                (row, column.as_str(), id, frame, previous),
                (13, "frame", 1, 4, 2)
            );
        }
        other => panic!("{other:?}"),
    }
    let options = HighdReadOptions {
        frame_repair: FrameRepair::SortAndFill,
    };
    let repaired = read_highd_with(dir.path(), "01", options).unwrap();
    assert_eq!(repaired.repairs.frames_interpolated, 1);
    assert_frame_3_of_track_1_interpolated(&repaired.recording, "frame gap");
}

#[test]
fn duplicate_frames_are_an_error_or_dropped() {
    let dir = fixture_copy();
    edit(&dir, "tracks", |lines| {
        let copy = lines[9].clone();
        lines.insert(10, copy);
    });
    assert!(matches!(
        read_err(&dir),
        DataError::FrameOrder {
            row: 11,
            frame: 3,
            previous: 3,
            id: 1,
            ..
        }
    ));
    let options = HighdReadOptions {
        frame_repair: FrameRepair::SortAndFill,
    };
    let repaired = read_highd_with(dir.path(), "01", options).unwrap();
    assert_eq!(repaired.repairs.duplicate_rows_dropped, 1);
    assert_eq!(
        repaired.recording,
        read_highd(fixture_copy().path(), "01").unwrap()
    );
}

#[test]
fn tracks_meta_that_disagrees_with_the_rows() {
    let dir = fixture_copy();
    // Line 3 of tracksMeta is track 1.
    set_cell(&dir, "tracksMeta", 3, "finalFrame", "5");
    match read_err(&dir) {
        DataError::InvalidValue {
            path, row, column, ..
        } => {
            assert_eq!(path, file(&dir, "tracksMeta"));
            assert_eq!((row, column.as_str()), (3, "finalFrame"));
        }
        other => panic!("{other:?}"),
    }

    let dir = fixture_copy();
    edit(&dir, "tracksMeta", |lines| {
        let extra = lines[1].replacen(",3,", ",9,", 1);
        lines.push(extra);
    });
    // The appended line 6 is a track 9 with no rows.
    assert!(
        matches!(read_err(&dir), DataError::InvalidValue { row: 6, ref column, .. } if column == "id")
    );
}

#[test]
fn invalid_values_in_tracks_meta() {
    for (column, value) in [("drivingDirection", "3"), ("id", "0"), ("width", "-4.5")] {
        let dir = fixture_copy();
        set_cell(&dir, "tracksMeta", 2, column, value);
        match read_err(&dir) {
            DataError::InvalidValue {
                path,
                row,
                column: c,
                ..
            } => {
                assert_eq!(path, file(&dir, "tracksMeta"));
                assert_eq!((row, c.as_str()), (2, column));
            }
            other => panic!("{column}: {other:?}"),
        }
    }
    let dir = fixture_copy();
    set_cell(&dir, "tracksMeta", 3, "id", "3");
    assert!(
        matches!(read_err(&dir), DataError::InvalidValue { row: 3, .. }),
        "duplicate id"
    );
}

#[test]
fn random_corruption_never_panics() {
    let clean = fs::read(file(&fixture_copy(), "tracks")).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let alphabet = b"0123456789.,-+eE\n\r\" aNn;";
    let dir = fixture_copy();
    let mut failures = 0;
    for _ in 0..300 {
        let mut bytes = clean.clone();
        for _ in 0..rng.gen_range(1..6) {
            let i = rng.gen_range(0..bytes.len());
            match rng.gen_range(0..3) {
                0 => bytes[i] = alphabet[rng.gen_range(0..alphabet.len())],
                1 => {
                    bytes.remove(i);
                }
                _ => bytes.insert(i, alphabet[rng.gen_range(0..alphabet.len())]),
            }
        }
        fs::write(file(&dir, "tracks"), &bytes).unwrap();
        if read_highd(dir.path(), "01").is_err() {
            failures += 1;
        }
    }
    // Most random edits break something the reader checks; the point is that none panics.
    assert!(
        failures > 200,
        "only {failures} of 300 corrupted files were rejected"
    );
}

/// A synthetic recording large enough (several MB) for the reader to parse in parallel
/// chunks; the same file with a quoted header name is parsed in one piece by the csv crate.
fn large_recording() -> (TempDir, usize) {
    let dir = tempfile::tempdir().unwrap();
    let config = mmntp_data::SimulationConfig {
        minutes: 2.0,
        ..Default::default()
    };
    let (synthetic, paths) = mmntp_data::write_synthetic(dir.path(), "01", &config).unwrap();
    assert!(
        fs::metadata(&paths.tracks).unwrap().len() > 2 << 20,
        "large enough to be chunked"
    );
    (dir, synthetic.recording.rows())
}

/// Runs `f` in a 4-thread pool: the reader cuts a large file into one chunk per thread of
/// the current pool, so the chunked path runs as such on a 1- or 2-core machine too.
fn in_four_threads<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    rayon::ThreadPoolBuilder::new()
        .num_threads(4)
        .build()
        .unwrap()
        .install(f)
}

fn quote_header(dir: &TempDir) {
    edit(dir, "tracks", |lines| {
        lines[0] = lines[0].replacen("frame", "\"frame\"", 1)
    });
}

#[test]
fn chunked_and_single_piece_parsing_agree() {
    in_four_threads(|| {
        let (dir, rows) = large_recording();
        let chunked = read_highd(dir.path(), "01").unwrap();
        assert_eq!(chunked.rows(), rows);
        quote_header(&dir);
        let single = read_highd(dir.path(), "01").unwrap();
        assert_eq!(chunked, single);
    })
}

#[test]
fn a_quoted_cell_deep_in_a_large_file_is_read_by_the_csv_parser() {
    in_four_threads(|| {
        // The chunk holding the quote finds it on its own thread; the whole file then goes
        // through the csv crate, which strips the quotes: the same recording either way.
        let (dir, rows) = large_recording();
        let chunked = read_highd(dir.path(), "01").unwrap();
        edit(&dir, "tracks", |lines| {
            let line = rows - 10;
            let (frame, rest) = lines[line].split_once(',').unwrap();
            lines[line] = format!("\"{frame}\",{rest}");
        });
        let text = fs::read_to_string(file(&dir, "tracks")).unwrap();
        assert_eq!(text.matches('"').count(), 2);
        assert_eq!(read_highd(dir.path(), "01").unwrap(), chunked);
    })
}

#[test]
fn errors_deep_in_a_large_file_name_the_right_line_in_both_parsers() {
    in_four_threads(|| {
        for quoted in [false, true] {
            let (dir, rows) = large_recording();
            let last_line = rows + 1;
            set_cell(&dir, "tracks", last_line - 3, "yVelocity", "fast");
            if quoted {
                quote_header(&dir);
            }
            match read_err(&dir) {
                DataError::InvalidNumber { row, column, .. } => {
                    assert_eq!(
                        (row, column.as_str()),
                        (last_line - 3, "yVelocity"),
                        "quoted={quoted}"
                    );
                }
                other => panic!("quoted={quoted}: {other:?}"),
            }
            // An earlier error of another kind wins, as it would reading line by line.
            set_cell(&dir, "tracks", 10, "id", "999999");
            assert!(
                matches!(
                    read_err(&dir),
                    DataError::UnknownTrack {
                        row: 10,
                        id: 999999,
                        ..
                    }
                ),
                "quoted={quoted}"
            );
        }
    })
}

#[test]
fn line_numbers_stay_true_with_crlf_and_blank_lines() {
    // Line 4 of tracks.csv is track 2's frame 1; line 4 of tracksMeta is track 4.
    for (name, column) in [("tracks", "x"), ("tracksMeta", "width")] {
        for quoted in [false, true] {
            let dir = fixture_copy();
            set_cell(&dir, name, 4, column, "?");
            if quoted {
                edit(&dir, name, |lines| {
                    let (first, rest) = lines[0].split_once(',').unwrap();
                    lines[0] = format!("\"{first}\",{rest}");
                });
            }
            // A blank line after line 2 pushes the broken line to 5; CRLF everywhere.
            let path = file(&dir, name);
            let text = fs::read_to_string(&path).unwrap();
            let mut lines: Vec<&str> = text.lines().collect();
            lines.insert(2, "");
            fs::write(&path, lines.join("\r\n") + "\r\n").unwrap();
            match read_err(&dir) {
                DataError::InvalidNumber { row, column: c, .. } => {
                    assert_eq!((row, c.as_str()), (5, column), "{name} quoted={quoted}");
                }
                other => panic!("{name} quoted={quoted}: {other:?}"),
            }
        }
    }
}

#[test]
fn extreme_frame_numbers_are_errors_not_overflows() {
    let huge = "999999999999999999";
    let dir = fixture_copy();
    // tracksMeta line 2 is track 3; tracks line 3 is track 3's frame 1.
    set_cell(&dir, "tracksMeta", 2, "initialFrame", &format!("-{huge}"));
    set_cell(&dir, "tracksMeta", 2, "finalFrame", huge);
    set_cell(&dir, "tracks", 3, "frame", &format!("-{huge}"));
    assert!(matches!(
        read_err(&dir),
        DataError::FrameGap { row: 7, id: 3, .. }
    ));
    let options = HighdReadOptions {
        frame_repair: FrameRepair::SortAndFill,
    };
    let err = read_highd_with(dir.path(), "01", options).unwrap_err();
    assert!(
        matches!(err, DataError::FrameGap { row: 7, id: 3, .. }),
        "too long to fill: {err:?}"
    );
}

#[test]
fn lane_ids_outside_the_track_carriageway_name_row_and_column() {
    // The fixture's markings: 3 upper (lanes 2, 3) and 3 lower (lanes 5, 6, after the
    // median id 4). Track 1 (line 2) drives on the lower carriageway.
    for lane in ["99", "0", "-3", "2"] {
        let dir = fixture_copy();
        set_cell(&dir, "tracks", 2, "laneId", lane);
        match read_err(&dir) {
            DataError::InvalidValue {
                path,
                row,
                column,
                message,
            } => {
                assert_eq!(path, file(&dir, "tracks"));
                assert_eq!((row, column.as_str()), (2, "laneId"));
                assert!(message.contains(&format!("lane {lane} ")), "{message}");
            }
            other => panic!("lane {lane}: {other:?}"),
        }
    }
}

fn read_repaired(dir: &TempDir) -> Result<mmntp_data::highd::HighdRead, DataError> {
    let options = HighdReadOptions {
        frame_repair: FrameRepair::SortAndFill,
    };
    read_highd_with(dir.path(), "01", options)
}

#[test]
fn missing_values_in_used_columns_are_dropped_and_interpolated_with_repair() {
    // Track 1's frame 3 is line 10; each kind of missing value in a few of the columns the
    // reader uses (a real, an integer, the id itself).
    for (column, value) in [
        ("x", "NaN"),
        ("yVelocity", "inf"),
        ("xAcceleration", ""),
        ("laneId", "nan"),
        ("precedingId", " "),
        ("frame", "-inf"),
        ("id", ""),
    ] {
        let dir = fixture_copy();
        set_cell(&dir, "tracks", 10, column, value);
        let err = read_err(&dir);
        assert!(
            matches!(
                &err,
                DataError::NonFinite { row: 10, column: c, .. }
                | DataError::InvalidNumber { row: 10, column: c, .. } if c == column
            ),
            "{column}={value:?}: {err:?}"
        );
        let repaired = read_repaired(&dir).unwrap_or_else(|e| panic!("{column}: {e}"));
        let r = repaired.repairs;
        assert_eq!(
            (
                r.rows_with_missing_values,
                r.frames_interpolated,
                r.tracks_repaired
            ),
            (1, 1, 1),
            "{column}"
        );
        assert_frame_3_of_track_1_interpolated(&repaired.recording, column);
        // Every other track is untouched.
        let clean = read_highd(fixture_copy().path(), "01").unwrap();
        assert_eq!(repaired.recording.tracks.len(), clean.tracks.len());
        for (a, b) in repaired.recording.tracks.iter().zip(&clean.tracks) {
            if a.id != 1 {
                assert_eq!(a, b, "{column}");
            }
        }
    }
}

#[test]
fn missing_values_at_a_tracks_ends_shorten_it() {
    let dir = fixture_copy();
    // Track 1's first frame (line 2) and last frame (line 14).
    set_cell(&dir, "tracks", 2, "y", "NaN");
    set_cell(&dir, "tracks", 14, "x", "");
    let repaired = read_repaired(&dir).unwrap();
    let t = repaired
        .recording
        .tracks
        .iter()
        .find(|t| t.id == 1)
        .unwrap();
    assert_eq!(t.frame, vec![2, 3]);
    assert_eq!(repaired.repairs.rows_with_missing_values, 2);
    assert_eq!(repaired.repairs.frames_interpolated, 0);
}

#[test]
fn repair_leaves_non_numbers_and_metadata_errors_alone() {
    let dir = fixture_copy();
    set_cell(&dir, "tracks", 10, "x", "abc");
    assert!(matches!(
        read_repaired(&dir),
        Err(DataError::InvalidNumber { row: 10, .. })
    ));
    let dir = fixture_copy();
    set_cell(&dir, "tracksMeta", 2, "height", "nan");
    assert!(matches!(
        read_repaired(&dir),
        Err(DataError::NonFinite { row: 2, .. })
    ));
    // Every row of track 1 missing: nothing is left to keep.
    let dir = fixture_copy();
    for line in [2, 6, 10, 14] {
        set_cell(&dir, "tracks", line, "x", "NaN");
    }
    assert!(matches!(
        read_repaired(&dir),
        Err(DataError::InvalidValue { ref column, .. }) if column == "id"
    ));
}

#[test]
fn columns_the_reader_does_not_use_may_hold_anything() {
    // thw, ttc and dhw are derived values the pipeline recomputes; highD itself writes
    // placeholders there, so NaN or text in them is no reason to reject a recording.
    let dir = fixture_copy();
    set_cell(&dir, "tracks", 10, "thw", "NaN");
    set_cell(&dir, "tracks", 6, "ttc", "n/a");
    set_cell(&dir, "tracks", 14, "dhw", "");
    let read = read_highd_with(dir.path(), "01", HighdReadOptions::default()).unwrap();
    assert_eq!(
        read.recording,
        read_highd(fixture_copy().path(), "01").unwrap()
    );
    assert_eq!(read.repairs, mmntp_data::highd::FrameRepairs::default());
}

/// Track 1 of the fixture lost its frame-3 row and got it back by interpolation.
fn assert_frame_3_of_track_1_interpolated(recording: &mmntp_data::Recording, context: &str) {
    let t = recording.tracks.iter().find(|t| t.id == 1).unwrap();
    assert_eq!(t.frame, vec![1, 2, 3, 4], "{context}");
    // Midpoint of frames 2 (x 101.20) and 4 (x 103.60): 102.40, the dropped row's value.
    assert!((t.x[2] - 102.4).abs() < 1e-9, "{context}: {}", t.x[2]);
    // The lane is carried from frame 2, not taken from the dropped row.
    assert_eq!(t.lane_id[2], 6, "{context}");
}
