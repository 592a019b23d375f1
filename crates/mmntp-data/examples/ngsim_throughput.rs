//! Reading speed of the NGSIM readers on a generated US-101-like file (both layouts).
//!
//! `cargo run --release -p mmntp-data --example ngsim_throughput -- [rows]`

use std::io::Write;
use std::time::Instant;

use mmntp_data::{read_ngsim_portal_csv, read_ngsim_text, NgsimOptions};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let rows: usize = std::env::args()
        .nth(1)
        .map(|a| a.parse())
        .transpose()?
        .unwrap_or(1_000_000);
    let dir = tempfile::tempdir()?;
    let text = dir.path().join("trajectories.txt");
    let csv = dir.path().join("portal.csv");
    let mut t = std::io::BufWriter::new(std::fs::File::create(&text)?);
    let mut c = std::io::BufWriter::new(std::fs::File::create(&csv)?);
    writeln!(c, "Vehicle_ID,Frame_ID,Total_Frames,Global_Time,Local_X,Local_Y,Global_X,Global_Y,v_length,v_Width,v_Class,v_Vel,v_Acc,Lane_ID,O_Zone,D_Zone,Int_ID,Section_ID,Direction,Movement,Preceding,Following,Space_Headway,Time_Headway,Location")?;
    // 500 frames per vehicle, vehicles entering every 5 frames on 5 lanes.
    let per_vehicle = 500;
    for i in 0..rows {
        let vehicle = i / per_vehicle + 1;
        let k = (i % per_vehicle) as f64;
        let frame = (vehicle * 5 + i % per_vehicle) as u64;
        let lane = vehicle % 5 + 1;
        let local_x = 6.0 + 12.0 * (lane - 1) as f64 + 0.3 * (k * 0.1).sin();
        let local_y = 20.0 + 4.5 * k;
        let time = 1118846979700u64 + 100 * frame;
        writeln!(t, "{vehicle:5} {frame:6} {per_vehicle:4} {time} {local_x:8.3} {local_y:9.3} 6451137.641 1873344.962 15.0 6.0 2 45.00 0.00 {lane} 0 0 0.00 0.00")?;
        writeln!(c, "{vehicle},{frame},{per_vehicle},{time},{local_x:.3},{local_y:.3},6451137.641,1873344.962,15.0,6.0,2,45.0,0.0,{lane},,,,,,,0,0,0.0,0.0,us-101")?;
    }
    drop((t, c));
    let options = NgsimOptions::default();
    for (name, path) in [("text", &text), ("portal csv", &csv)] {
        let start = Instant::now();
        let cpu_start = process_cpu_seconds();
        let reading = if name == "text" {
            read_ngsim_text(path, &options)?
        } else {
            read_ngsim_portal_csv(path, &options)?
        };
        let seconds = start.elapsed().as_secs_f64();
        let cpu = process_cpu_seconds().zip(cpu_start).map(|(b, a)| b - a);
        let n: usize = reading.periods.iter().map(|p| p.recording.rows()).sum();
        println!(
            "{name}: {n} rows in {seconds:.3} s wall = {:.2} M rows/s (tracks, neighbours included)",
            n as f64 / seconds / 1e6
        );
        if let Some(cpu) = cpu {
            // On a shared machine wall time includes waiting for a core.
            println!(
                "  CPU time {cpu:.3} s = {:.2} M rows/s per core",
                n as f64 / cpu / 1e6
            );
        }
        let mut tracks = reading.periods[0].recording.tracks.clone();
        let start = Instant::now();
        mmntp_data::fill_neighbours(&mut tracks);
        println!(
            "  of which neighbours: {:.3} s",
            start.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

/// The process's CPU time over all threads (Linux `/proc/self/stat` utime + stime, assuming
/// the usual 100 ticks per second), `None` elsewhere.
fn process_cpu_seconds() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &text[text.rfind(')')? + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}
