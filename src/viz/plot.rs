//! Plots as SVG, drawn with `plotters` (its SVG backend only: text stays text, so no font
//! files are needed): overlaid histograms, grouped bars with category labels, and lines.
//! Axes span the data. Data that would draw an empty or one-point plot (no values, one
//! value, one logged point) gives a sentence that says what there is instead ([`Drawn`]).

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

/// A plot, or the sentence that stands in for one with too little to draw.
#[derive(Debug, Clone, PartialEq)]
pub enum Drawn {
    /// The SVG text.
    Svg(String),
    /// What the data holds, when a plot of it would be empty or a single point.
    Sentence(String),
}

impl Drawn {
    /// The SVG text, if a plot was drawn.
    pub fn svg(&self) -> Option<&str> {
        match self {
            Drawn::Svg(s) => Some(s),
            Drawn::Sentence(_) => None,
        }
    }
}

/// A number as a plot's sentence prints it.
fn shown(v: f64) -> String {
    if v.fract() == 0.0 && v.abs() < 1e15 {
        format!("{v:.0}")
    } else if v.abs() < 1e-3 || v.abs() >= 1e5 {
        format!("{v:.3e}")
    } else {
        format!("{v:.4}")
    }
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
    if hi - lo <= 1e-12 * hi.abs().max(lo.abs()).max(1e-300) {
        // One value: a small window around it (never reached by the plots below, which
        // say so in a sentence instead, but kept sane for any caller).
        let pad = (0.1 * lo.abs()).max(1e-9);
        return (lo - pad, hi + pad);
    }
    (lo, hi)
}

/// Histograms of several groups over shared bins, overlaid half transparent; with fewer
/// than two distinct finite values, a sentence saying what they are.
pub fn histogram_svg(
    title: &str,
    x_label: &str,
    groups: &[(String, Vec<f64>)],
    bins: usize,
) -> Result<Drawn, PlotError> {
    let finite = || {
        groups
            .iter()
            .flat_map(|(_, v)| v.iter().copied().filter(|x| x.is_finite()))
    };
    let n = finite().count();
    let first = finite().next();
    if let Some(v) = first.filter(|v| finite().all(|x| x == *v)) {
        let names: Vec<&str> = groups
            .iter()
            .filter(|(_, v)| !v.is_empty())
            .map(|(g, _)| g.as_str())
            .collect();
        return Ok(Drawn::Sentence(format!(
            "Every one of the {n} values ({}) is {x_label} = {}: nothing to plot.",
            names.join(", "),
            shown(v)
        )));
    }
    if first.is_none() {
        return Ok(Drawn::Sentence("No values to plot.".into()));
    }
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
    Ok(Drawn::Svg(svg))
}

/// Grouped bars: for each category, one bar per group (`None`: no bar), values in 0..=1
/// drawn as percentages; with no bar at all, a sentence.
pub fn rate_bars_svg(
    title: &str,
    categories: &[String],
    groups: &[(String, Vec<Option<f64>>)],
) -> Result<Drawn, PlotError> {
    if groups.iter().all(|(_, v)| v.iter().all(Option::is_none)) {
        return Ok(Drawn::Sentence("No rates to plot.".into()));
    }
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
    Ok(Drawn::Svg(svg))
}

/// Lines through (x, y) points, one per named series; `log_y` for a logarithmic y axis
/// (non-positive values are left out there). With fewer than two points to draw, a
/// sentence giving the one there is.
pub fn lines_svg(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[(String, Vec<(f64, f64)>)],
    log_y: bool,
) -> Result<Drawn, PlotError> {
    let keep = |y: f64| y.is_finite() && (!log_y || y > 0.0);
    let points: Vec<(f64, f64)> = series
        .iter()
        .flat_map(|(_, p)| p.iter().copied().filter(|q| q.0.is_finite() && keep(q.1)))
        .collect();
    match points.as_slice() {
        [] => return Ok(Drawn::Sentence("No points to plot.".into())),
        [(x, y)] => {
            return Ok(Drawn::Sentence(format!(
                "One point only: {x_label} {}, {y_label} {}.",
                shown(*x),
                shown(*y)
            )));
        }
        _ => {}
    }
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
    Ok(Drawn::Svg(svg))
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
        let h = h.svg().unwrap();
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
        assert!(b.svg().unwrap().contains("cube+pear"));
        let l = lines_svg(
            "loss",
            "step",
            "loss",
            &[("m".into(), vec![(0.0, 1.0), (10.0, 0.1)])],
            true,
        )
        .unwrap();
        let l = l.svg().unwrap();
        assert!(l.contains("<polyline") || l.contains("<path"), "{l}");
    }

    /// The numbers on the x axis of a plotters SVG: its tick labels.
    fn tick_values(svg: &str) -> Vec<f64> {
        svg.split("</text>")
            .filter_map(|t| t.rsplit('>').next()?.trim().parse::<f64>().ok())
            .collect()
    }

    #[test]
    fn axes_span_the_data() {
        // Q1 values in 0..0.05 get an axis over 0..0.05, not -0.5..0.5.
        let q1: Vec<f64> = (0..50).map(|i| i as f64 * 0.001).collect();
        let h = histogram_svg("Q1", "Q1", &[("synthesis".into(), q1)], 10).unwrap();
        let ticks = tick_values(h.svg().unwrap());
        assert!(!ticks.is_empty());
        assert!(
            ticks
                .iter()
                .all(|t| (-1e-9..=0.06).contains(t) || *t >= 1.0),
            "{ticks:?}"
        );
        assert!(ticks.iter().any(|t| *t > 0.0 && *t < 0.05), "{ticks:?}");
    }

    #[test]
    fn too_little_data_is_a_sentence_not_an_empty_plot() {
        let flat = histogram_svg(
            "Q1 by source",
            "Q1",
            &[("generated".into(), vec![0.0; 16])],
            20,
        )
        .unwrap();
        assert_eq!(
            flat,
            Drawn::Sentence(
                "Every one of the 16 values (generated) is Q1 = 0: nothing to plot.".into()
            )
        );
        let none = histogram_svg("PN", "PN", &[("a".into(), vec![f64::NAN])], 20).unwrap();
        assert_eq!(none, Drawn::Sentence("No values to plot.".into()));
        let one = lines_svg(
            "success",
            "environment steps",
            "success rate",
            &[("success".into(), vec![(512.0, 0.25)])],
            false,
        )
        .unwrap();
        assert_eq!(
            one,
            Drawn::Sentence("One point only: environment steps 512, success rate 0.2500.".into())
        );
        let bars = rate_bars_svg("lift", &["a".into()], &[("train".into(), vec![None])]).unwrap();
        assert!(matches!(bars, Drawn::Sentence(_)));
    }
}
