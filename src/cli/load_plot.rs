//! The load test's PNG: throughput (top) and p50 / p99 latency (bottom) against concurrency
//! (or offered rate), one colour per CSV written by `focusreg load`.
//!
//! Rendered with `plotters`' bitmap backend and a font compiled into the binary, so it works
//! on a machine without any font installed (a container, CI).

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Args as ClapArgs;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

#[derive(ClapArgs, Debug)]
pub struct Args {
    /// CSV files written by `focusreg load --csv` (one series each, named after the file).
    #[arg(required = true, num_args = 1..)]
    csv: Vec<PathBuf>,
    /// The PNG to write.
    #[arg(long)]
    out: PathBuf,
}

/// One CSV's points: x (clients or offered rate), throughput, p50, p99.
pub struct Series {
    pub name: String,
    pub x_label: &'static str,
    pub points: Vec<[f64; 4]>,
}

/// Reads the columns the plot needs from a `focusreg load` CSV.
pub fn read_series(path: &Path) -> anyhow::Result<Series> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().context("empty CSV")?.split(',').collect();
    let col =
        |name: &str| header.iter().position(|h| *h == name).with_context(|| format!("no column {name}"));
    let (clients, rate) = (col("clients")?, col("rate_rps")?);
    let (tp, p50, p99) = (col("throughput_rps")?, col("p50_ms")?, col("p99_ms")?);
    let mut points = Vec::new();
    let mut open_loop = false;
    for line in lines.filter(|l| !l.trim().is_empty()) {
        let f: Vec<&str> = line.split(',').collect();
        let num = |k: usize| f.get(k).and_then(|v| v.parse::<f64>().ok()).unwrap_or(f64::NAN);
        let x = if num(clients).is_finite() {
            num(clients)
        } else {
            open_loop = true;
            num(rate)
        };
        points.push([x, num(tp), num(p50), num(p99)]);
    }
    let name = path.file_stem().map_or_else(|| "series".into(), |s| s.to_string_lossy().into_owned());
    Ok(Series { name, x_label: if open_loop { "offered rate (req/s)" } else { "clients" }, points })
}

fn finite_max(it: impl Iterator<Item = f64>) -> f64 {
    it.filter(|v| v.is_finite()).fold(0.0, f64::max)
}

/// Draws the series into `out` (PNG, 900x900).
pub fn plot(series: &[Series], out: &Path) -> anyhow::Result<()> {
    if series.iter().all(|s| s.points.is_empty()) {
        bail!("nothing to plot");
    }
    // Idempotent: the same bytes registered again.
    register_font("sans-serif", FontStyle::Normal, epaint_default_fonts::UBUNTU_LIGHT)
        .map_err(|_| anyhow::anyhow!("the embedded font does not load"))?;
    let x_max = finite_max(series.iter().flat_map(|s| s.points.iter().map(|p| p[0]))).max(1.0) * 1.05;
    let tp_max = finite_max(series.iter().flat_map(|s| s.points.iter().map(|p| p[1]))).max(0.1) * 1.15;
    let lat_max =
        finite_max(series.iter().flat_map(|s| s.points.iter().map(|p| p[3].max(p[2])))).max(1.0) * 1.15;
    let x_label = series[0].x_label;
    let root = BitMapBackend::new(out, (900, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, bottom) = root.split_vertically(450);
    let colors =
        [RGBColor(31, 119, 180), RGBColor(214, 39, 40), RGBColor(44, 160, 44), RGBColor(148, 103, 189)];

    let mut chart = ChartBuilder::on(&top)
        .caption("throughput", ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..x_max, 0.0..tp_max)?;
    chart.configure_mesh().x_desc(x_label).y_desc("req/s").label_style(("sans-serif", 15)).draw()?;
    for (k, s) in series.iter().enumerate() {
        let c = colors[k % colors.len()];
        let pts: Vec<(f64, f64)> =
            s.points.iter().map(|p| (p[0], p[1])).filter(|p| p.1.is_finite()).collect();
        chart
            .draw_series(LineSeries::new(pts.clone(), c.stroke_width(2)))?
            .label(s.name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        chart.draw_series(pts.iter().map(|&p| Circle::new(p, 4, c.filled())))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .label_font(("sans-serif", 15))
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;

    let mut chart = ChartBuilder::on(&bottom)
        .caption("latency: p50 (solid), p99 (dashed)", ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(75)
        .build_cartesian_2d(0.0..x_max, 0.0..lat_max)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc("ms")
        .y_label_formatter(&|v| format!("{v:.0}"))
        .label_style(("sans-serif", 15))
        .draw()?;
    for (k, s) in series.iter().enumerate() {
        let c = colors[k % colors.len()];
        let p50: Vec<(f64, f64)> =
            s.points.iter().map(|p| (p[0], p[2])).filter(|p| p.1.is_finite()).collect();
        let p99: Vec<(f64, f64)> =
            s.points.iter().map(|p| (p[0], p[3])).filter(|p| p.1.is_finite()).collect();
        chart
            .draw_series(LineSeries::new(p50, c.stroke_width(2)))?
            .label(s.name.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        chart.draw_series(DashedLineSeries::new(p99, 8, 5, c.stroke_width(2)))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .label_font(("sans-serif", 15))
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present().with_context(|| format!("writing {}", out.display()))?;
    Ok(())
}

/// `focusreg load-plot`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let series = args.csv.iter().map(|p| read_series(p)).collect::<anyhow::Result<Vec<_>>>()?;
    plot(&series, &args.out)?;
    println!("wrote {}", args.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plots_two_series_without_system_fonts() {
        let dir = tempfile::tempdir().unwrap();
        let csv = |name: &str, tp: f64| {
            let p = dir.path().join(name);
            let mut s = String::from("mode,clients,rate_rps,throughput_rps,p50_ms,p99_ms\n");
            for c in [1, 2, 4, 8] {
                s += &format!("closed,{c},,{},{},{}\n", tp * c as f64 / (1.0 + c as f64), 100 * c, 150 * c);
            }
            std::fs::write(&p, s).unwrap();
            p
        };
        let series =
            [read_series(&csv("before.csv", 1.0)).unwrap(), read_series(&csv("after.csv", 1.3)).unwrap()];
        assert_eq!(series[1].name, "after");
        assert_eq!(series[0].points[3], [8.0, 8.0 / 9.0, 800.0, 1200.0]);
        let out = dir.path().join("plot.png");
        plot(&series, &out).unwrap();
        let png = std::fs::read(&out).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        assert!(png.len() > 5_000, "a real picture, not an empty canvas: {} bytes", png.len());
    }
}
