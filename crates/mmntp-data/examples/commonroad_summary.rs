//! Prints what the CommonRoad reader makes of scenario files.
//!
//! `cargo run -p mmntp-data --example commonroad_summary -- FILE.xml...`

fn main() -> Result<(), Box<dyn std::error::Error>> {
    for path in std::env::args().skip(1) {
        let reading = mmntp_data::read_commonroad(&path)?;
        let rec = &reading.recording;
        println!(
            "{} ({}): {} vehicles, {} rows, {:.0} Hz, heading {:.1} deg",
            reading.benchmark_id,
            reading.version,
            rec.tracks.len(),
            rec.rows(),
            rec.frame_rate,
            reading.travel_heading.to_degrees()
        );
        let widths: Vec<String> = rec
            .lower_lane_markings
            .windows(2)
            .map(|w| format!("{:.2}", w[1] - w[0]))
            .collect();
        println!(
            "  lanes {:?}, widths [{}] m",
            reading.lanes,
            widths.join(", ")
        );
        println!(
            "  states outside lanelets: {}",
            reading.states_outside_lanelets
        );
        for m in &reading.lane_changes {
            println!(
                "  vehicle {} at step {}: lanelet {} -> {} (lane {} -> {}), adjacency {:?}",
                m.track,
                m.frame,
                m.from_lanelet,
                m.to_lanelet,
                m.from_lane_id,
                m.to_lane_id,
                m.adjacency
            );
        }
    }
    Ok(())
}
