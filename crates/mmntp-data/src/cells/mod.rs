//! The readers' one CSV layer: typed cell parsing with the file, row and column in every
//! error, the fast number parser ([`number`], also highD's printer), headed tables
//! ([`table::Table`]: whole file, true editor lines; [`CsvTable`]: streamed) and the input
//! bytes every reader starts from ([`read_bytes`]).

pub(crate) mod number;
pub(crate) mod table;

use std::path::Path;

use crate::error::{DataError, Result};

/// `data` cut into pieces of about `piece_bytes` each, every cut just after a line end, so
/// the pieces can be parsed in parallel: the one chunker of the line readers (highD's tracks
/// file, NGSIM's text and CSV). No piece is empty; an empty `data` gives none.
pub(crate) fn line_pieces(data: &[u8], piece_bytes: usize) -> Vec<&[u8]> {
    let piece_bytes = piece_bytes.max(1);
    let mut pieces = Vec::new();
    let mut rest = data;
    while !rest.is_empty() {
        let cut = if rest.len() <= piece_bytes {
            rest.len()
        } else {
            rest[piece_bytes..]
                .iter()
                .position(|&b| b == b'\n')
                .map_or(rest.len(), |p| piece_bytes + p + 1)
        };
        pieces.push(&rest[..cut]);
        rest = &rest[cut..];
    }
    pieces
}

/// Where a cell came from, for error messages.
pub(crate) struct Cell<'a> {
    pub path: &'a Path,
    pub row: usize,
    pub column: &'a str,
}

impl Cell<'_> {
    pub fn invalid(&self, value: &[u8], expected: &'static str) -> DataError {
        DataError::InvalidNumber {
            path: self.path.to_path_buf(),
            row: self.row,
            column: self.column.to_string(),
            value: String::from_utf8_lossy(value).into_owned(),
            expected,
        }
    }

    pub fn real(&self, value: &[u8]) -> Result<f64> {
        // The fast parser first; what it does not take (Unicode blanks around the number)
        // goes through `str` as before.
        if let Some(v) = number::parse_f64(value).filter(|v| v.is_finite()) {
            return Ok(v);
        }
        std::str::from_utf8(value)
            .ok()
            .and_then(|s| s.trim().parse::<f64>().ok())
            .filter(|v| v.is_finite())
            .ok_or_else(|| self.invalid(value, "finite number"))
    }

    /// An integer, also accepted when written as an integral float (`121.0`).
    pub fn integer(&self, value: &[u8]) -> Result<i64> {
        let v = value.trim_ascii();
        let digits = v.strip_prefix(b"-").unwrap_or(v);
        if !digits.is_empty() && digits.len() < 18 && digits.iter().all(u8::is_ascii_digit) {
            let magnitude = digits
                .iter()
                .fold(0i64, |acc, d| acc * 10 + i64::from(d - b'0'));
            return Ok(if v[0] == b'-' { -magnitude } else { magnitude });
        }
        std::str::from_utf8(v)
            .ok()
            .and_then(|s| s.parse::<f64>().ok())
            .filter(|f| f.is_finite() && f.fract() == 0.0 && f.abs() < 9.0e15)
            .map(|f| f as i64)
            .ok_or_else(|| self.invalid(value, "integer"))
    }

    pub fn positive(&self, value: &[u8]) -> Result<f64> {
        let v = self.real(value)?;
        if v > 0.0 {
            Ok(v)
        } else {
            Err(DataError::InvalidValue {
                path: self.path.to_path_buf(),
                row: self.row,
                column: self.column.to_string(),
                message: format!("a vehicle dimension must be positive, got {v}"),
            })
        }
    }

    /// A vehicle id below 2^31, so readers can hand out fresh ids above the largest one.
    pub fn vehicle_id(&self, value: &[u8]) -> Result<u32> {
        let id = self.integer(value)?;
        u32::try_from(id)
            .ok()
            .filter(|&i| i < 1 << 31)
            .ok_or_else(|| DataError::InvalidValue {
                path: self.path.to_path_buf(),
                row: self.row,
                column: self.column.to_string(),
                message: format!("vehicle id {id} is not in 0..2^31"),
            })
    }

    pub fn lane(&self, value: &[u8]) -> Result<i32> {
        let lane = self.integer(value)?;
        i32::try_from(lane).map_err(|_| self.invalid(value, "lane id"))
    }
}

/// Reads a whole recording file through the project's one input layer
/// ([`mmntp_io::read_input_bytes`]: a regular file up to its length, a pipe once, binary
/// streams refused) and turns old-Mac line ends (CR only, no LF anywhere) into LF, so every
/// reader sees lines.
pub(crate) fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    let mut bytes = mmntp_io::read_input_bytes(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    if !bytes.contains(&b'\n') && bytes.contains(&b'\r') {
        for b in &mut bytes {
            if *b == b'\r' {
                *b = b'\n';
            }
        }
    }
    Ok(bytes)
}

/// [`read_bytes`] as UTF-8 text.
pub(crate) fn read_text(path: &Path) -> Result<String> {
    String::from_utf8(read_bytes(path)?).map_err(|_| DataError::Io {
        path: path.to_path_buf(),
        source: std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            "stream did not contain valid UTF-8",
        ),
    })
}

/// Refuses a header naming a column twice (compared as the readers look names up: BOM and
/// surrounding blanks stripped, ASCII case ignored); empty cells are ignored.
pub(crate) fn check_unique_header(path: &Path, header: &csv::ByteRecord) -> Result<()> {
    let key = |h: &[u8]| {
        let h = h.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(h);
        h.trim_ascii().to_ascii_lowercase()
    };
    let mut names: Vec<Vec<u8>> = header.iter().map(key).filter(|k| !k.is_empty()).collect();
    names.sort_unstable();
    if let Some(pair) = names.windows(2).find(|p| p[0] == p[1]) {
        return Err(DataError::DuplicateColumn {
            path: path.to_path_buf(),
            column: String::from_utf8_lossy(&pair[0]).into_owned(),
        });
    }
    Ok(())
}

/// A headed CSV file read row by row, columns looked up by name.
pub(crate) struct CsvTable {
    pub path: std::path::PathBuf,
    header: csv::ByteRecord,
    reader: csv::Reader<mmntp_io::Input>,
}

impl CsvTable {
    pub fn open(path: &Path) -> Result<Self> {
        let file = mmntp_io::open_input(path).map_err(|source| DataError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut reader = csv::ReaderBuilder::new()
            .has_headers(true)
            .flexible(true)
            .from_reader(file);
        let header = reader
            .byte_headers()
            .map_err(|e| csv_error(path, e))?
            .clone();
        if header.is_empty() || (header.len() == 1 && header[0].trim_ascii().is_empty()) {
            return Err(DataError::Empty {
                path: path.to_path_buf(),
            });
        }
        check_unique_header(path, &header)?;
        Ok(CsvTable {
            path: path.to_path_buf(),
            header,
            reader,
        })
    }

    pub fn optional_column(&self, name: &str) -> Option<usize> {
        self.header.iter().position(|h| {
            let h = h.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(h);
            h.trim_ascii() == name.as_bytes()
        })
    }

    pub fn column(&self, name: &str) -> Result<usize> {
        self.optional_column(name)
            .ok_or_else(|| DataError::MissingColumn {
                path: self.path.clone(),
                column: name.to_string(),
            })
    }

    /// Reads the next non-blank row into `record`; returns its 1-based line, `None` at the
    /// end. A row with fewer cells than the header is an error.
    pub fn next_row(&mut self, record: &mut csv::ByteRecord) -> Result<Option<usize>> {
        loop {
            if !self
                .reader
                .read_byte_record(record)
                .map_err(|e| csv_error(&self.path, e))?
            {
                return Ok(None);
            }
            let row = record.position().map_or(0, |p| p.line() as usize);
            if record.len() == 1 && record[0].trim_ascii().is_empty() {
                continue;
            }
            if record.len() < self.header.len() {
                return Err(DataError::TruncatedRow {
                    path: self.path.clone(),
                    row,
                    expected: self.header.len(),
                    found: record.len(),
                    positional: false,
                });
            }
            return Ok(Some(row));
        }
    }
}

pub(crate) fn csv_error(path: &Path, e: csv::Error) -> DataError {
    DataError::Csv {
        path: path.to_path_buf(),
        row: e.position().map_or(0, |p| p.line() as usize),
        message: e.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_pieces_cut_after_line_ends_and_cover_the_data() {
        let data = b"aa\nbbbb\nc\n\ndd";
        for piece_bytes in 0..=data.len() + 1 {
            let pieces = line_pieces(data, piece_bytes);
            assert_eq!(pieces.concat(), data, "{piece_bytes}");
            let (last, rest) = pieces.split_last().unwrap();
            assert!(!last.is_empty());
            for p in rest {
                assert!(
                    p.ends_with(b"\n") && p.len() >= piece_bytes,
                    "{piece_bytes}: {p:?}"
                );
            }
        }
        // One piece where the data is no longer than a piece; none for no data.
        assert_eq!(line_pieces(data, data.len()), vec![&data[..]]);
        assert!(line_pieces(b"", 4).is_empty());
        assert_eq!(
            line_pieces(b"ab\ncd\n", 1),
            vec![&b"ab\n"[..], &b"cd\n"[..]]
        );
    }
}
