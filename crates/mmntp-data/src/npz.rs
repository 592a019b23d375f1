//! NPZ export of a prepared dataset, for NumPy/PyTorch users (the arrays are listed in the
//! crate README, "Prepared datasets and NPZ export").
//!
//! Array names are `<split>/<array>` (`train/inputs`, ...) plus `recording_names`,
//! `feature_names` and `stats/*`; `numpy.load` gives them back under those keys. Entries are
//! stored uncompressed, like `numpy.savez`.

use std::io::{Seek, Write};
use std::path::Path;

use npyz::WriterBuilder;
use zip::write::SimpleFileOptions;

use crate::dataset::Dataset;
use crate::error::DataError;
use crate::features::{FEATURES, FEATURE_NAMES};
use crate::split::Split;

struct Npz<W: Write + Seek> {
    zip: zip::ZipWriter<W>,
}

impl<W: Write + Seek> Npz<W> {
    fn array<T: npyz::AutoSerialize + Copy>(
        &mut self,
        name: &str,
        shape: &[u64],
        data: &[T],
    ) -> std::io::Result<()> {
        let dtype = T::default_dtype();
        self.write(name, shape, dtype, data.iter())
    }

    fn write<'a, T: npyz::Serialize + ?Sized + 'a>(
        &mut self,
        name: &str,
        shape: &[u64],
        dtype: npyz::DType,
        rows: impl Iterator<Item = &'a T>,
    ) -> std::io::Result<()> {
        let bytes: u64 = shape.iter().product::<u64>() * dtype.num_bytes().unwrap_or(8) as u64;
        let options = SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored)
            .large_file(bytes >= u64::from(u32::MAX) - 4096);
        self.zip
            .start_file(format!("{name}.npy"), options)
            .map_err(std::io::Error::other)?;
        let mut writer = npyz::WriteOptions::new()
            .dtype(dtype)
            .shape(shape)
            .writer(&mut self.zip)
            .begin_nd()?;
        for row in rows {
            writer.push(row)?;
        }
        writer.finish()
    }

    /// A 1-d array of strings as NumPy unicode (`<U{n}`, n = the longest name).
    fn strings(&mut self, name: &str, values: &[String]) -> std::io::Result<()> {
        let width = values
            .iter()
            .map(|s| s.chars().count())
            .max()
            .unwrap_or(1)
            .max(1);
        let dtype = npyz::DType::Plain(
            format!("<U{width}")
                .parse::<npyz::TypeStr>()
                .map_err(std::io::Error::other)?,
        );
        self.write(
            name,
            &[values.len() as u64],
            dtype,
            values.iter().map(String::as_str),
        )
    }
}

/// Writes `dataset` as an `.npz` archive at `path` (atomically: a temporary file in the same
/// directory, then a rename).
pub fn export_npz(dataset: &Dataset, path: &Path) -> Result<(), DataError> {
    let io = |source| DataError::Io {
        path: path.to_owned(),
        source,
    };
    let file = mmntp_io::OutputFile::create(path).map_err(io)?;
    let mut npz = Npz {
        zip: zip::ZipWriter::new(std::io::BufWriter::new(file)),
    };
    write_arrays(dataset, &mut npz).map_err(io)?;
    let buffered = npz.zip.finish().map_err(|e| io(std::io::Error::other(e)))?;
    let file = buffered.into_inner().map_err(|e| io(e.into_error()))?;
    file.commit().map_err(io)?;
    Ok(())
}

fn write_arrays<W: Write + Seek>(dataset: &Dataset, npz: &mut Npz<W>) -> std::io::Result<()> {
    let names: Vec<String> = FEATURE_NAMES.iter().map(|s| (*s).to_owned()).collect();
    npz.strings("recording_names", &dataset.recordings)?;
    npz.strings("feature_names", &names)?;
    let stats = &dataset.statistics;
    npz.array("stats/input_min", &[FEATURES as u64], &stats.input_min)?;
    npz.array("stats/input_max", &[FEATURES as u64], &stats.input_max)?;
    npz.array("stats/target_min", &[2], &stats.target_min)?;
    npz.array("stats/target_max", &[2], &stats.target_max)?;
    for split in Split::ALL {
        let set = dataset.split(split);
        let n = set.len() as u64;
        let (o, p, c) = (
            set.observed as u64,
            set.predicted as u64,
            set.change_periods as u64,
        );
        let name = |array: &str| format!("{}/{array}", split.name());
        npz.array(&name("inputs"), &[n, o, FEATURES as u64], &set.inputs)?;
        npz.array(
            &name("inputs_normalised"),
            &[n, o, FEATURES as u64],
            &set.inputs_normalised,
        )?;
        npz.array(&name("history"), &[n, o, 2], &set.history)?;
        npz.array(&name("targets"), &[n, p, 2], &set.targets)?;
        npz.array(&name("labels"), &[n, o + p], &set.labels)?;
        npz.array(&name("man_types"), &[n, c + 1], &set.man_types)?;
        npz.array(&name("man_times"), &[n, c], &set.man_times)?;
        npz.array(&name("track_id"), &[n], &set.track_id)?;
        npz.array(&name("recording"), &[n], &set.recording)?;
        npz.array(&name("frame"), &[n], &set.last_observed_frame)?;
        npz.array(&name("direction"), &[n], &set.direction)?;
        npz.array(&name("origin_x"), &[n], &set.origin_x)?;
        npz.array(&name("origin_y"), &[n], &set.origin_y)?;
        npz.array(&name("last_velocity"), &[n, 2], &set.last_velocity)?;
    }
    Ok(())
}
