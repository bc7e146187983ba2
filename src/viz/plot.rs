//! Plots as SVG, drawn with `plotters` (its SVG backend only: text stays text, so no font
//! files are needed): overlaid histograms, grouped bars with category labels, and lines.

use plotters::prelude::*;

/// A plot that could not be drawn.
#[derive(Debug, thiserror::Error)]
#[error("plot {title:?}: {message}")]
pub struct PlotError {
    /// The plot's title.
    pub title: String,
    /// What plotters said.
    pub message: String,
}

/// Plot size in pixels.
pub const PLOT_SIZE: (u32, u32) = (640, 400);

fn fail(title: &str) -> impl Fn(String) -> PlotError + '_ {
    move |message| PlotError {
        title: title.to_string(),
        message,
    }
}

fn color(i: usize) -> RGBColor {
    const COLORS: [RGBColor; 6] = [
        RGBColor(31, 119, 180),
        RGBColor(255, 127, 14),
        RGBColor(44, 160, 44),
        RGBColor(214, 39, 40),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
    ];
    COLORS[i % COLORS.len()]
}

/// The range of `values`, widened when empty or flat.
fn span(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if lo > hi {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-12 {
        return (lo - 0.5, hi + 0.5);
    }
    (lo, hi)
}

/// Histograms of several groups over shared bins, overlaid half transparent.
pub fn histogram_svg(
    title: &str,
    x_label: &str,
    groups: &[(String, Vec<f64>)],
    bins: usize,
) -> Result<String, PlotError> {
    let bins = bins.max(1);
    let (lo, hi) = span(groups.iter().flat_map(|(_, v)| v.iter().copied()));
    let width = (hi - lo) / bins as f64;
    let counts: Vec<Vec<f64>> = groups
        .iter()
        .map(|(_, v)| {
            let mut c = vec![0.0; bins];
            for x in v.iter().filter(|x| x.is_finite()) {
                let b = (((x - lo) / width) as usize).min(bins - 1);
                c[b] += 1.0;
            }
            c
        })
        .collect();
    let top = counts.iter().flatten().copied().fold(1.0, f64::max) * 1.1;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, PLOT_SIZE).into_drawing_area();
        let e = |x: &dyn std::fmt::Display| x.to_string();
        root.fill(&WHITE).map_err(|x| fail(title)(e(&x)))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(lo..hi, 0.0..top)
            .map_err(|x| fail(title)(e(&x)))?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc("grasps")
            .draw()
            .map_err(|x| fail(title)(e(&x)))?;
        for (g, ((name, _), c)) in groups.iter().zip(&counts).enumerate() {
            let col = color(g);
            chart
                .draw_series(
                    c.iter()
                        .enumerate()
                        .filter(|(_, n)| **n > 0.0)
                        .map(|(b, n)| {
                            let x0 = lo + b as f64 * width;
                            Rectangle::new([(x0, 0.0), (x0 + width, *n)], col.mix(0.45).filled())
                        }),
                )
                .map_err(|x| fail(title)(e(&x)))?
                .label(format!("{name} ({})", groups[g].1.len()))
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], col.filled()));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|x| fail(title)(e(&x)))?;
        root.present().map_err(|x| fail(title)(e(&x)))?;
    }
    Ok(svg)
}

/// Grouped bars: for each category, one bar per group (`None`: no bar), values in 0..=1
/// drawn as percentages.
pub fn rate_bars_svg(
    title: &str,
    categories: &[String],
    groups: &[(String, Vec<Option<f64>>)],
) -> Result<String, PlotError> {
    let n = categories.len().max(1);
    let per = groups.len().max(1);
    let width = 0.8 / per as f64;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, PLOT_SIZE).into_drawing_area();
        let e = |x: &dyn std::fmt::Display| x.to_string();
        root.fill(&WHITE).map_err(|x| fail(title)(e(&x)))?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(70)
            .y_label_area_size(56)
            .build_cartesian_2d(-0.5..(n as f64 - 0.5), 0.0..105.0)
            .map_err(|x| fail(title)(e(&x)))?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(0)
            .y_desc("success %")
            .draw()
            .map_err(|x| fail(title)(e(&x)))?;
        for (g, (name, values)) in groups.iter().enumerate() {
            let col = color(g);
            chart
                .draw_series(values.iter().enumerate().filter_map(|(k, v)| {
                    let v = (*v)?;
                    let x0 = k as f64 - 0.4 + g as f64 * width;
                    Some(Rectangle::new(
                        [(x0, 0.0), (x0 + width, 100.0 * v)],
                        col.filled(),
                    ))
                }))
                .map_err(|x| fail(title)(e(&x)))?
                .label(name.clone())
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], col.filled()));
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(|x| fail(title)(e(&x)))?;
        // Category names under their bars, turned to fit.
        for (k, c) in categories.iter().enumerate() {
            let (px, py) = chart.backend_coord(&(k as f64, 0.0));
            let style = ("sans-serif", 12)
                .into_font()
                .transform(FontTransform::Rotate270)
                .color(&BLACK);
            root.draw(&Text::new(c.clone(), (px - 6, py + 64), style))
                .map_err(|x| fail(title)(e(&x)))?;
        }
        root.present().map_err(|x| fail(title)(e(&x)))?;
    }
    Ok(svg)
}

/// Lines through (x, y) points, one per named series; `log_y` for a logarithmic y axis
/// (non-positive values are left out there).
pub fn lines_svg(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[(String, Vec<(f64, f64)>)],
    log_y: bool,
) -> Result<String, PlotError> {
    let keep = |y: f64| y.is_finite() && (!log_y || y > 0.0);
    let (x0, x1) = span(series.iter().flat_map(|(_, p)| p.iter().map(|q| q.0)));
    let (y0, y1) = span(
        series
            .iter()
            .flat_map(|(_, p)| p.iter().map(|q| q.1))
            .filter(|y| keep(*y)),
    );
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, PLOT_SIZE).into_drawing_area();
        let e = |x: &dyn std::fmt::Display| x.to_string();
        root.fill(&WHITE).map_err(|x| fail(title)(e(&x)))?;
        let mut builder = ChartBuilder::on(&root);
        builder
            .caption(title, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(64);
        macro_rules! finish {
            ($chart:expr) => {{
                let mut chart = $chart.map_err(|x| fail(title)(e(&x)))?;
                chart
                    .configure_mesh()
                    .x_desc(x_label)
                    .y_desc(y_label)
                    .draw()
                    .map_err(|x| fail(title)(e(&x)))?;
                for (g, (name, pts)) in series.iter().enumerate() {
                    let col = color(g);
                    chart
                        .draw_series(LineSeries::new(
                            pts.iter().copied().filter(|p| keep(p.1)),
                            col.stroke_width(2),
                        ))
                        .map_err(|x| fail(title)(e(&x)))?
                        .label(name.clone())
                        .legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 14, y)], col.stroke_width(2))
                        });
                }
                chart
                    .configure_series_labels()
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK)
                    .draw()
                    .map_err(|x| fail(title)(e(&x)))?;
            }};
        }
        if log_y {
            finish!(builder.build_cartesian_2d(x0..x1, (y0 * 0.9..y1 * 1.1).log_scale()));
        } else {
            let pad = 0.05 * (y1 - y0);
            finish!(builder.build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad)));
        }
        root.present().map_err(|x| fail(title)(e(&x)))?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plots_are_svg_with_their_titles_and_bars() {
        let h = histogram_svg(
            "Q1",
            "Q1",
            &[("a".into(), vec![0.1, 0.2, 0.2]), ("b".into(), vec![0.3])],
            4,
        )
        .unwrap();
        assert!(
            h.starts_with("<svg") && h.contains("\nQ1\n</text>"),
            "{}",
            &h[..h.len().min(600)]
        );
        assert!(h.matches("<rect").count() >= 4, "{h}");
        let b = rate_bars_svg(
            "success",
            &["cube+pear".into()],
            &[("train".into(), vec![Some(0.5)])],
        )
        .unwrap();
        assert!(b.contains("cube+pear"));
        let l = lines_svg(
            "loss",
            "step",
            "loss",
            &[("m".into(), vec![(0.0, 1.0), (10.0, 0.1)])],
            true,
        )
        .unwrap();
        assert!(l.contains("<polyline") || l.contains("<path"), "{l}");
    }
}
