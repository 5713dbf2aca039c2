//! `focusreg load` against a real server, in short bounded runs (the long ones are documented
//! in BENCHMARKS.md): a closed-loop sweep writing its CSV and PNG, and an open-loop run that
//! samples the server's memory and loses no request (the CI version of the soak).

mod common;

use std::path::Path;
use std::process::Command;

use common::*;

/// Runs `focusreg load` and returns its standard output.
fn load(server: &Server, set: &Path, extra: &[&str]) -> String {
    let out = Command::new(BIN)
        .args(["load", "--server", &server.grpc_url(), "--http", &format!("http://{}", server.http)])
        .args(["--model", "nut", "--object", "nut", "--set"])
        .arg(set)
        .args(extra)
        .env("RUST_LOG", "warn")
        .output()
        .expect("run focusreg load");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "focusreg load failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// The CSV as (header, rows of fields).
fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).expect("read csv");
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(String::from).collect();
    (header, lines.map(|l| l.split(',').map(String::from).collect()).collect())
}

fn field<'a>(header: &[String], row: &'a [String], name: &str) -> &'a str {
    &row[header.iter().position(|h| h == name).unwrap_or_else(|| panic!("no column {name}"))]
}

#[test]
fn closed_loop_sweep_writes_csv_cpu_ceiling_and_plot() {
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 2, 11);
    let server = Server::start_ready(&tmp.path().join("data"), &[]);
    upload_ready(server.http, "nut", &set.model_bytes());
    let (csv, png) = (tmp.path().join("sweep.csv"), tmp.path().join("sweep.png"));
    let stdout = load(
        &server,
        &set.root,
        &["--concurrency", "1,2", "--requests", "3", "--duration-s", "120", "--csv", csv.to_str().unwrap()],
    );
    eprintln!("{stdout}");
    // The plot from the CSV, as sweep.sh draws it.
    let out = Command::new(BIN).arg("load-plot").arg(&csv).arg("--out").arg(&png).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let png = std::fs::read(&png).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");

    let (header, rows) = read_csv(&csv);
    assert_eq!(rows.len(), 2, "one row per concurrency level");
    for (row, clients) in rows.iter().zip(["1", "2"]) {
        assert_eq!(field(&header, row, "mode"), "closed");
        assert_eq!(field(&header, row, "clients"), clients);
        assert_eq!(field(&header, row, "sent"), "3");
        assert_eq!(field(&header, row, "ok"), "3", "every request answered: {row:?}");
        assert_eq!(field(&header, row, "error_rate"), "0.0000");
        let tp: f64 = field(&header, row, "throughput_rps").parse().unwrap();
        let (p50, p99): (f64, f64) =
            (field(&header, row, "p50_ms").parse().unwrap(), field(&header, row, "p99_ms").parse().unwrap());
        assert!(tp > 0.0 && p50 > 0.0 && p99 >= p50, "{row:?}");
        // The server's CPU time per request over this level and the ceiling it puts on the
        // throughput of its cores; a level cannot go faster than its ceiling (allowing for the
        // scrapes' rounding on a short level).
        let cpu: f64 = field(&header, row, "cpu_s_per_request").parse().unwrap();
        let ceiling: f64 = field(&header, row, "cpu_ceiling_rps").parse().unwrap();
        let share: f64 = field(&header, row, "ceiling_share").parse().unwrap();
        assert!(cpu > 0.0 && ceiling > 0.0, "{row:?}");
        assert!(share > 0.0 && share < 1.5, "{row:?}");
    }
}

/// `--duration-s` of the short soak (at 0.2 requests/s: a few registrations on a CI machine).
const SOAK_S: &str = "30";

#[test]
fn open_loop_short_soak_loses_nothing_and_samples_memory() {
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 2, 12);
    let server = Server::start_ready(&tmp.path().join("data"), &[]);
    upload_ready(server.http, "nut", &set.model_bytes());
    let (csv, rss) = (tmp.path().join("soak.csv"), tmp.path().join("rss.csv"));
    let stdout = load(
        &server,
        &set.root,
        &[
            ["--rate", "0.2", "--requests", "1000", "--duration-s", SOAK_S, "--rss-every-s", "2"].as_slice(),
            &["--csv", csv.to_str().unwrap(), "--rss-csv", rss.to_str().unwrap()],
        ]
        .concat(),
    );
    eprintln!("{stdout}");
    assert!(stdout.contains("lost requests (sent, not answered OK): 0"), "{stdout}");
    // The run is bounded by its duration, not the request count: due at 0, 5, ..., 30 s.
    let (header, rows) = read_csv(&csv);
    assert_eq!(rows.len(), 1);
    let sent: usize = field(&header, &rows[0], "sent").parse().unwrap();
    assert!((6..=7).contains(&sent), "{sent} requests issued in {SOAK_S} s at 0.2/s");
    assert_eq!(field(&header, &rows[0], "mode"), "open");
    let samples = std::fs::read_to_string(&rss).unwrap();
    let values: Vec<f64> =
        samples.lines().skip(1).map(|l| l.split(',').nth(1).unwrap().parse().unwrap()).collect();
    assert!(values.len() >= 5, "resident memory sampled: {samples}");
    assert!(values.iter().all(|&v| v > 1e6), "a real resident size: {samples}");
}
