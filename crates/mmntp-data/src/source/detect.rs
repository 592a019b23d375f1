//! Which [`Format`] input paths are in, from what they hold: the first line of a tracks or
//! NGSIM file, the root of an XML file, the files of a directory. Used where a user leaves
//! out `--format`; every input must agree, and an input nothing recognises is an error that
//! asks for the format.

use std::fs::File;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};

use super::{invalid, Format};
use crate::DataError;

/// The one format of all `inputs`, or an error naming the input that is not recognised or
/// the two inputs that disagree.
pub fn detect(inputs: &[PathBuf]) -> Result<Format, DataError> {
    let mut found: Option<(Format, &Path)> = None;
    for input in inputs {
        let format = detect_one(input)?;
        match found {
            Some((first, path)) if first != format => {
                return Err(invalid(
                    input,
                    format!(
                        "holds {} recordings but {} holds {}: give --format, or the inputs of \
                         one format",
                        format.name(),
                        path.display(),
                        first.name()
                    ),
                ))
            }
            Some(_) => {}
            None => found = Some((format, input)),
        }
    }
    found
        .map(|(format, _)| format)
        .ok_or_else(|| invalid(Path::new("."), "no inputs to tell the format from".into()))
}

fn unknown(path: &Path, what: &str) -> DataError {
    invalid(
        path,
        format!("cannot tell its format ({what}): give --format highd, ngsim, commonroad or exid"),
    )
}

/// A path's file name in lower case, as the rules below compare it ("" without one).
fn lower_name(path: &Path) -> String {
    path.file_name()
        .and_then(|n| n.to_str())
        .unwrap_or_default()
        .to_ascii_lowercase()
}

/// The format of one input path.
fn detect_one(input: &Path) -> Result<Format, DataError> {
    if !input.exists() {
        return Err(invalid(input, "no such file or directory".into()));
    }
    if input.is_dir() {
        return detect_dir(input);
    }
    let name = lower_name(input);
    if name.ends_with(".xml") {
        return if xml_root(input)?.as_deref() == Some("commonRoad") {
            Ok(Format::CommonRoad)
        } else {
            Err(unknown(input, "an XML file whose root is not <commonRoad>"))
        };
    }
    let line = first_line(input)?;
    if name.ends_with("_tracks.csv") {
        if let Some(format) = tracks_header(&line) {
            return Ok(format);
        }
    }
    if is_ngsim_line(&line) {
        return Ok(Format::Ngsim);
    }
    Err(unknown(
        input,
        "its first line is neither a highD or exiD tracks header, an NGSIM portal header nor \
         an NGSIM text row",
    ))
}

/// A directory of CommonRoad XML files or of highD/exiD `XX_tracks.csv` recordings.
fn detect_dir(dir: &Path) -> Result<Format, DataError> {
    let io = |source| DataError::Io {
        path: dir.to_path_buf(),
        source,
    };
    let mut tracks = Vec::new();
    let mut xml = false;
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let path = entry.map_err(io)?.path();
        let name = lower_name(&path);
        if name.ends_with("_tracks.csv") {
            tracks.push(path);
        } else if name.ends_with(".xml") {
            xml = true;
        }
    }
    tracks.sort();
    match (tracks.first(), xml) {
        (Some(_), true) => Err(unknown(
            dir,
            "the directory holds both XX_tracks.csv files and XML files",
        )),
        (Some(first), false) => tracks_header(&first_line(first)?).ok_or_else(|| {
            unknown(
                first,
                "its header has neither highD's `id` nor exiD's `trackId` column",
            )
        }),
        (None, true) => Ok(Format::CommonRoad),
        (None, false) => Err(unknown(
            dir,
            "the directory holds no XX_tracks.csv file and no XML file",
        )),
    }
}

/// highD's tracks header has `frame`, `id`, `x`, `y`; exiD's has `trackId`, `frame`,
/// `xCenter`, `yCenter`.
fn tracks_header(line: &str) -> Option<Format> {
    let columns: Vec<&str> = line
        .split(',')
        .map(|c| c.trim().trim_matches('"'))
        .collect();
    let has = |name: &str| columns.contains(&name);
    if has("trackId") && has("frame") && has("xCenter") && has("yCenter") {
        Some(Format::Exid)
    } else if has("id") && has("frame") && has("x") && has("y") {
        Some(Format::Highd)
    } else {
        None
    }
}

/// A portal CSV header (`Vehicle_ID,Frame_ID,...`) or a row of the original whitespace text
/// files: 18 numbers.
fn is_ngsim_line(line: &str) -> bool {
    let first = line.split([',', ' ', '\t']).find(|f| !f.is_empty());
    if first.map(|f| f.trim_matches('"')) == Some("Vehicle_ID") {
        return true;
    }
    let fields: Vec<&str> = line.split_whitespace().collect();
    fields.len() == 18 && fields.iter().all(|f| f.parse::<f64>().is_ok())
}

/// The first line of a text file (at most 64 KiB of it), without its line break.
fn first_line(path: &Path) -> Result<String, DataError> {
    let io = |source| DataError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut line = Vec::new();
    BufReader::new(File::open(path).map_err(io)?)
        .take(64 << 10)
        .read_until(b'\n', &mut line)
        .map_err(io)?;
    let text = String::from_utf8_lossy(&line);
    Ok(text.trim_start_matches('\u{feff}').trim_end().to_string())
}

/// The name of the first element of an XML file (after its declaration and comments), read
/// from at most its first 64 KiB.
fn xml_root(path: &Path) -> Result<Option<String>, DataError> {
    let io = |source| DataError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut head = Vec::new();
    File::open(path)
        .map_err(io)?
        .take(64 << 10)
        .read_to_end(&mut head)
        .map_err(io)?;
    let text = String::from_utf8_lossy(&head);
    let mut rest = text.as_ref();
    while let Some(start) = rest.find('<') {
        rest = &rest[start + 1..];
        if rest.starts_with('?') || rest.starts_with('!') {
            continue;
        }
        let name: String = rest
            .chars()
            .take_while(|c| !c.is_whitespace() && *c != '>' && *c != '/')
            .collect();
        return Ok(Some(name));
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let path = dir.join(name);
        std::fs::write(&path, text).unwrap();
        path
    }

    #[test]
    fn each_format_is_told_by_what_its_files_hold() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        let highd = root.join("highd");
        std::fs::create_dir(&highd).unwrap();
        let highd_tracks = write(
            &highd,
            "01_tracks.csv",
            "frame,id,x,y,width,height\n1,1,0,0,4,2\n",
        );
        let exid = root.join("exid");
        std::fs::create_dir(&exid).unwrap();
        write(
            &exid,
            "39_tracks.csv",
            "recordingId,trackId,frame,trackLifetime,xCenter,yCenter,heading\n",
        );
        let portal = write(
            root,
            "portal.csv",
            "Vehicle_ID,Frame_ID,Total_Frames\n1,2,3\n",
        );
        let text = write(
            root,
            "trajectories-0750am-0805am.txt",
            "   2  13  437  1118846980200  16.467  35.381  6451137.641  1873344.962  14.5  \
             4.9  2  40.00  0.00  2  0  0  0.00  0.00\n",
        );
        let xml = write(
            root,
            "scene.xml",
            "<?xml version=\"1.0\" ?>\n<!-- a comment -->\n<commonRoad benchmarkID=\"x\">\n",
        );
        for (input, format) in [
            (&highd, Format::Highd),
            (&highd_tracks, Format::Highd),
            (&exid, Format::Exid),
            (&portal, Format::Ngsim),
            (&text, Format::Ngsim),
            (&xml, Format::CommonRoad),
            (&root.to_path_buf(), Format::CommonRoad),
        ] {
            assert_eq!(
                detect(std::slice::from_ref(input)).unwrap(),
                format,
                "{input:?}"
            );
        }
        assert_eq!(
            detect(&[highd.clone(), highd_tracks]).unwrap(),
            Format::Highd
        );
    }

    #[test]
    fn an_unknown_input_or_a_mix_of_formats_asks_for_the_format() {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path();
        let notes = write(root, "notes.csv", "a,b,c\n1,2,3\n");
        let error = detect(&[notes]).unwrap_err().to_string();
        assert!(
            error.contains("notes.csv") && error.contains("give --format"),
            "{error}"
        );
        let other_xml = write(root, "other.xml", "<?xml version=\"1.0\"?><osm/>");
        let error = detect(&[other_xml]).unwrap_err().to_string();
        assert!(error.contains("<commonRoad>"), "{error}");
        let xml = write(root, "scene.xml", "<commonRoad/>");
        let portal = write(root, "portal.csv", "Vehicle_ID,Frame_ID\n");
        let error = detect(&[xml, portal]).unwrap_err().to_string();
        assert!(
            error.contains("portal.csv: holds NGSIM recordings but")
                && error.contains("scene.xml holds CommonRoad"),
            "{error}"
        );
        let empty = root.join("empty");
        std::fs::create_dir(&empty).unwrap();
        let error = detect(&[empty]).unwrap_err().to_string();
        assert!(
            error.contains("no XX_tracks.csv file and no XML file"),
            "{error}"
        );
    }
}
