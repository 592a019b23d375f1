//! The CSV layer of the readers of headed files read whole (highD's three files): columns
//! by header name, records with their true 1-based editor line ([`LineCounter`]), and typed
//! cells through the fast number parser ([`super::number`]) whose errors name the file, the
//! line and the column (`InvalidNumber`, `NonFinite`, `InvalidValue`, `TruncatedRow`).

use std::path::{Path, PathBuf};

use csv::{ByteRecord, ReaderBuilder};

use super::number::{parse_f64, parse_i64};
use crate::error::{DataError, Result};

/// A file's header and the cell parsers that name the file, line and column on failure.
pub(crate) struct Columns {
    pub(crate) path: PathBuf,
    pub(crate) headers: ByteRecord,
    /// Rows of `XX_tracks.csv` with a missing value (see [`is_missing_value`]) are kept as
    /// placeholders marked in [`ParsedRows::missing`] instead of failing the read.
    pub(crate) drop_missing: bool,
}

/// Whether a cell parse failed on a missing value: an empty cell, NaN or an infinity (what
/// exporters write for "no measurement"), as opposed to text that is no number at all.
pub(crate) fn is_missing_value(error: &DataError) -> bool {
    match error {
        DataError::NonFinite { .. } => true,
        DataError::InvalidNumber { value, .. } => value.trim().is_empty(),
        _ => false,
    }
}

/// A CSV file with a header, read record by record without per-cell allocation.
pub(crate) struct Table {
    columns: Columns,
    reader: csv::Reader<std::io::Cursor<Vec<u8>>>,
    lines: LineCounter,
}

impl std::ops::Deref for Table {
    type Target = Columns;
    fn deref(&self) -> &Columns {
        &self.columns
    }
}

pub(crate) fn empty_header(headers: &ByteRecord) -> bool {
    headers
        .iter()
        .all(|h| h.iter().all(u8::is_ascii_whitespace))
}

pub(crate) fn read_file(path: &Path) -> Result<Vec<u8>> {
    super::read_bytes(path)
}

impl Table {
    pub(crate) fn open(path: &Path) -> Result<Self> {
        let bytes = read_file(path)?;
        let mut reader = ReaderBuilder::new()
            .has_headers(true)
            // Field counts are checked here so the error can name the row and both counts.
            .flexible(true)
            .from_reader(std::io::Cursor::new(bytes));
        let headers = reader
            .byte_headers()
            .map_err(|e| csv_error_at(path, e, 0))?
            .clone();
        if empty_header(&headers) {
            return Err(DataError::Empty {
                path: path.to_path_buf(),
            });
        }
        crate::cells::check_unique_header(path, &headers)?;
        Ok(Table {
            columns: Columns {
                path: path.to_path_buf(),
                headers,
                drop_missing: false,
            },
            reader,
            lines: LineCounter::new(1),
        })
    }

    /// Reads the next record; returns its 1-based line number, `None` at the end.
    pub(crate) fn next(&mut self, record: &mut ByteRecord) -> Result<Option<usize>> {
        let found = self.reader.read_byte_record(record);
        let bytes = self.reader.get_ref().get_ref();
        checked_record(found, bytes, &mut self.lines, &self.columns, record)
    }
}

/// Turns byte offsets into 1-based line numbers, moving forward only.
///
/// The csv crate's own `Position::line` counts lines as it consumes terminators, so after a
/// blank line or a `\r\n` it names an earlier line than the record's; counting here from the
/// record's first byte gives the line a user sees in an editor.
#[derive(Debug)]
pub(crate) struct LineCounter {
    byte: usize,
    line: usize,
}

impl LineCounter {
    /// A counter for a slice whose first byte is on line `first_line`.
    pub(crate) fn new(first_line: usize) -> Self {
        LineCounter {
            byte: 0,
            line: first_line,
        }
    }

    /// Line of the first byte at or after `offset` that is not a line terminator (the
    /// start of the record the csv reader says begins at `offset`).
    fn line_of_record(&mut self, bytes: &[u8], offset: usize) -> usize {
        let start = bytes[offset.min(bytes.len())..]
            .iter()
            .position(|&b| b != b'\n' && b != b'\r')
            .map_or(bytes.len(), |i| offset + i);
        let start = start.max(self.byte);
        for i in self.byte..start {
            // `\n`, `\r\n` and a lone `\r` each end one line.
            let ends_line =
                bytes[i] == b'\n' || (bytes[i] == b'\r' && bytes.get(i + 1) != Some(&b'\n'));
            self.line += usize::from(ends_line);
        }
        self.byte = start;
        self.line
    }
}

/// Checks a record just read from `bytes` (field count, line number).
pub(crate) fn checked_record(
    found: csv::Result<bool>,
    bytes: &[u8],
    lines: &mut LineCounter,
    columns: &Columns,
    record: &ByteRecord,
) -> Result<Option<usize>> {
    match found {
        Ok(false) => Ok(None),
        Ok(true) => {
            let offset = record.position().map_or(0, |p| p.byte() as usize);
            let row = lines.line_of_record(bytes, offset);
            if record.len() != columns.headers.len() {
                return Err(DataError::TruncatedRow {
                    path: columns.path.clone(),
                    row,
                    expected: columns.headers.len(),
                    found: record.len(),
                    positional: false,
                });
            }
            Ok(Some(row))
        }
        Err(e) => {
            let offset = e.position().map_or(0, |p| p.byte() as usize);
            let row = lines.line_of_record(bytes, offset);
            Err(csv_error_at(&columns.path, e, row))
        }
    }
}

impl Columns {
    pub(crate) fn optional_column(&self, name: &str) -> Option<usize> {
        self.headers.iter().position(|h| {
            let h = std::str::from_utf8(h).unwrap_or("");
            h.trim().trim_start_matches('\u{feff}') == name
        })
    }

    pub(crate) fn column(&self, name: &str) -> Result<usize> {
        self.optional_column(name)
            .ok_or_else(|| DataError::MissingColumn {
                path: self.path.clone(),
                column: name.to_string(),
            })
    }

    pub(crate) fn column_name(&self, column: usize) -> String {
        String::from_utf8_lossy(&self.headers[column])
            .trim()
            .to_string()
    }

    pub(crate) fn real(&self, record: &ByteRecord, column: usize, row: usize) -> Result<f64> {
        self.real_cell(&record[column], column, row)
    }

    pub(crate) fn real_cell(&self, cell: &[u8], column: usize, row: usize) -> Result<f64> {
        match parse_f64(cell) {
            Some(v) if v.is_finite() => Ok(v),
            Some(_) => Err(self.non_finite(cell, column, row)),
            None => Err(self.invalid_number(cell, column, row, "number")),
        }
    }

    pub(crate) fn int(&self, record: &ByteRecord, column: usize, row: usize) -> Result<i64> {
        self.int_cell(&record[column], column, row)
    }

    pub(crate) fn int_cell(&self, cell: &[u8], column: usize, row: usize) -> Result<i64> {
        // Nearly every integer cell (ids, frames, lanes) is plain digits: one pass, no trim.
        if (1..=18).contains(&cell.len()) {
            let mut value = 0i64;
            let plain = cell.iter().all(|&b| {
                let digit = b.wrapping_sub(b'0');
                value = value * 10 + i64::from(digit);
                digit <= 9
            });
            if plain {
                return Ok(value);
            }
        }
        match parse_i64(cell) {
            Some(v) => Ok(v),
            None => match parse_f64(cell) {
                Some(v) if !v.is_finite() => Err(self.non_finite(cell, column, row)),
                _ => Err(self.invalid_number(cell, column, row, "integer")),
            },
        }
    }

    /// An integer that must fit `T` (ids, lane ids); out of range is an invalid value.
    pub(crate) fn int_as<T: TryFrom<i64>>(
        &self,
        record: &ByteRecord,
        column: usize,
        row: usize,
        what: &str,
    ) -> Result<T> {
        self.int_cell_as(&record[column], column, row, what)
    }

    pub(crate) fn int_cell_as<T: TryFrom<i64>>(
        &self,
        cell: &[u8],
        column: usize,
        row: usize,
        what: &str,
    ) -> Result<T> {
        let v = self.int_cell(cell, column, row)?;
        T::try_from(v)
            .map_err(|_| self.invalid_value(column, row, format!("{v} is not a valid {what}")))
    }

    pub(crate) fn text<'r>(
        &self,
        record: &'r ByteRecord,
        column: usize,
        row: usize,
    ) -> Result<&'r str> {
        std::str::from_utf8(&record[column])
            .map(str::trim)
            .map_err(|_| self.invalid_value(column, row, "not valid UTF-8".into()))
    }

    #[cold]
    pub(crate) fn invalid_number(
        &self,
        cell: &[u8],
        column: usize,
        row: usize,
        expected: &'static str,
    ) -> DataError {
        DataError::InvalidNumber {
            path: self.path.clone(),
            row,
            column: self.column_name(column),
            value: String::from_utf8_lossy(cell).into_owned(),
            expected,
        }
    }

    #[cold]
    pub(crate) fn non_finite(&self, cell: &[u8], column: usize, row: usize) -> DataError {
        DataError::NonFinite {
            path: self.path.clone(),
            row,
            column: self.column_name(column),
            value: String::from_utf8_lossy(cell).into_owned(),
        }
    }

    #[cold]
    pub(crate) fn invalid_value(&self, column: usize, row: usize, message: String) -> DataError {
        DataError::InvalidValue {
            path: self.path.clone(),
            row,
            column: self.column_name(column),
            message,
        }
    }
}

pub(crate) fn csv_error_at(path: &Path, error: csv::Error, row: usize) -> DataError {
    let message = error.to_string();
    match error.into_kind() {
        csv::ErrorKind::Io(source) => DataError::Io {
            path: path.to_path_buf(),
            source,
        },
        _ => DataError::Csv {
            path: path.to_path_buf(),
            row,
            message,
        },
    }
}
