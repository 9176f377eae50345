//! PNG line charts (single and multi-panel) for experiment results and recordings. The font
//! is embedded (DejaVu Sans), so no system font configuration is needed.

use std::path::Path;
use std::sync::Once;

use anyhow::{Context, anyhow};
use plotters::coord::ranged1d::ValueFormatter;
use plotters::prelude::*;
use plotters::style::FontStyle;

const FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");
const FAMILY: &str = "sans-serif";

/// Colours assigned to series in order when a series does not choose one.
pub const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

/// One line of a chart.
#[derive(Debug, Clone)]
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    /// Palette colour when None.
    pub color: Option<RGBColor>,
    pub dashed: bool,
}

impl Series {
    pub fn new(label: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Series {
            label: label.into(),
            points,
            color: None,
            dashed: false,
        }
    }

    pub fn color(mut self, c: RGBColor) -> Self {
        self.color = Some(c);
        self
    }

    pub fn dashed(mut self) -> Self {
        self.dashed = true;
        self
    }
}

/// One panel of a multi-panel figure.
#[derive(Debug, Clone)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub log_y: bool,
}

impl Panel {
    pub fn new(
        title: impl Into<String>,
        x_label: impl Into<String>,
        y_label: impl Into<String>,
    ) -> Self {
        Panel {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series: Vec::new(),
            log_y: false,
        }
    }

    pub fn with(mut self, s: Series) -> Self {
        self.series.push(s);
        self
    }

    pub fn log_y(mut self) -> Self {
        self.log_y = true;
        self
    }
}

fn register_font() -> anyhow::Result<()> {
    static ONCE: Once = Once::new();
    let mut result = Ok(());
    ONCE.call_once(|| {
        result = plotters::style::register_font(FAMILY, FontStyle::Normal, FONT)
            .map_err(|_| anyhow!("cannot load the embedded plot font"));
    });
    result
}

/// A single chart of `series` written to `path` (PNG, 1200 x 700).
pub fn line_chart(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    log_y: bool,
) -> anyhow::Result<()> {
    let panel = Panel {
        title: title.to_string(),
        x_label: x_label.to_string(),
        y_label: y_label.to_string(),
        series: series.to_vec(),
        log_y,
    };
    panels(path, "", &[panel], 1, (1200, 700))
}

/// Panels laid out on a grid with `columns` columns, an optional overall title, written to
/// `path` (PNG of `size` pixels).
pub fn panels(
    path: &Path,
    title: &str,
    panels: &[Panel],
    columns: usize,
    size: (u32, u32),
) -> anyhow::Result<()> {
    register_font()?;
    if panels.is_empty() || columns == 0 {
        return Err(anyhow!("a figure needs at least one panel and one column"));
    }
    let rows = panels.len().div_ceil(columns);
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| anyhow!("{e}"))?;
    let body = if title.is_empty() {
        root.clone()
    } else {
        let (top, rest) = root.split_vertically(40);
        top.titled(title, (FAMILY, 26))
            .map_err(|e| anyhow!("{e}"))?;
        rest
    };
    let areas = body.split_evenly((rows, columns));
    for (panel, area) in panels.iter().zip(areas.iter()) {
        draw_panel(area, panel).with_context(|| format!("panel `{}`", panel.title))?;
    }
    root.present()
        .map_err(|e| anyhow!("{e}"))
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

fn ranges(panel: &Panel) -> ((f64, f64), (f64, f64)) {
    let mut x = (f64::INFINITY, f64::NEG_INFINITY);
    let mut y = (f64::INFINITY, f64::NEG_INFINITY);
    for s in &panel.series {
        for &(a, b) in &s.points {
            if !(a.is_finite() && b.is_finite()) || (panel.log_y && b <= 0.0) {
                continue;
            }
            x = (x.0.min(a), x.1.max(a));
            y = (y.0.min(b), y.1.max(b));
        }
    }
    if !x.0.is_finite() {
        x = (0.0, 1.0);
    }
    if !y.0.is_finite() {
        y = if panel.log_y { (1e-3, 1.0) } else { (0.0, 1.0) };
    }
    if x.1 <= x.0 {
        x.1 = x.0 + 1.0;
    }
    if panel.log_y {
        y = (y.0 * 0.8, y.1 * 1.25);
        // A log axis spanning less than a decade gets no labelled tick: snap to whole decades.
        if y.1 / y.0 < 10.0 {
            y = (
                10f64.powf(y.0.log10().floor()) * 0.9,
                10f64.powf(y.1.log10().ceil()),
            );
        }
    } else {
        let pad = ((y.1 - y.0) * 0.05).max(1e-9);
        y = (y.0 - pad, y.1 + pad);
    }
    (x, y)
}

fn draw_panel<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    panel: &Panel,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let (xr, yr) = ranges(panel);
    let mut builder = ChartBuilder::on(area);
    builder
        .caption(&panel.title, (FAMILY, 20))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(70);
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow!("{e:?}");
    if panel.log_y {
        let mut chart = builder
            .build_cartesian_2d(xr.0..xr.1, (yr.0..yr.1).log_scale())
            .map_err(err)?;
        draw_mesh(&mut chart, panel, Some(&log_axis_label))?;
        // A log axis has no place for the points at or below zero.
        draw_all_series(&mut chart, panel, |p| p.1 > 0.0)
    } else {
        let mut chart = builder
            .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
            .map_err(err)?;
        draw_mesh(&mut chart, panel, None)?;
        draw_all_series(&mut chart, panel, |_| true)
    }
}

/// A tick label of a log axis: three decimals in the usual range, else an exponent.
fn log_axis_label(v: &f64) -> String {
    if *v >= 0.01 && *v < 1000.0 {
        format!("{v:.3}")
    } else {
        format!("{v:.1e}")
    }
}

/// The panel's axes, their descriptions and grid; `y_label` formats the y ticks if given
/// (else plotters' default).
fn draw_mesh<DB, X, Y>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<X, Y>>,
    panel: &Panel,
    y_label: Option<&dyn Fn(&f64) -> String>,
) -> anyhow::Result<()>
where
    DB: DrawingBackend,
    DB::ErrorType: 'static,
    X: Ranged<ValueType = f64> + ValueFormatter<f64>,
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    let mut mesh = chart.configure_mesh();
    mesh.x_desc(&panel.x_label)
        .y_desc(&panel.y_label)
        .label_style((FAMILY, 14));
    if let Some(format) = y_label {
        mesh.y_label_formatter(format);
    }
    mesh.draw().map_err(|e| anyhow!("{e:?}"))
}

/// Every series of `panel`, with its finite points that `keep` accepts, and the legend.
fn draw_all_series<'a, DB, CT>(
    chart: &mut ChartContext<'a, DB, CT>,
    panel: &Panel,
    keep: impl Fn(&(f64, f64)) -> bool,
) -> anyhow::Result<()>
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
    CT: plotters::coord::CoordTranslate<From = (f64, f64)>,
{
    for (i, s) in panel.series.iter().enumerate() {
        let pts: Vec<(f64, f64)> = s
            .points
            .iter()
            .copied()
            .filter(|p| p.0.is_finite() && p.1.is_finite() && keep(p))
            .collect();
        draw_series(chart, s, i, pts)?;
    }
    finish_legend(chart, panel)
}

fn draw_series<'a, DB, CT>(
    chart: &mut ChartContext<'a, DB, CT>,
    s: &Series,
    index: usize,
    pts: Vec<(f64, f64)>,
) -> anyhow::Result<()>
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
    CT: plotters::coord::CoordTranslate<From = (f64, f64)>,
{
    let color = s.color.unwrap_or(PALETTE[index % PALETTE.len()]);
    let style = ShapeStyle::from(&color).stroke_width(2);
    let anno = if s.dashed {
        chart
            .draw_series(DashedLineSeries::new(pts, 8, 5, style))
            .map_err(|e| anyhow!("{e:?}"))?
    } else {
        chart
            .draw_series(LineSeries::new(pts, style))
            .map_err(|e| anyhow!("{e:?}"))?
    };
    if !s.label.is_empty() {
        anno.label(s.label.clone()).legend(move |(x, y)| {
            PathElement::new(
                vec![(x, y), (x + 20, y)],
                ShapeStyle::from(&color).stroke_width(2),
            )
        });
    }
    Ok(())
}

fn finish_legend<'a, DB, CT>(
    chart: &mut ChartContext<'a, DB, CT>,
    panel: &Panel,
) -> anyhow::Result<()>
where
    DB: DrawingBackend + 'a,
    DB::ErrorType: 'static,
    CT: plotters::coord::CoordTranslate<From = (f64, f64)>,
{
    if panel.series.iter().any(|s| !s.label.is_empty()) {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FAMILY, 14))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| anyhow!("{e:?}"))?;
    }
    Ok(())
}

/// Keeps at most `max_points` evenly spaced points (plots of 10 kHz-long runs stay small).
pub fn decimate(points: &[(f64, f64)], max_points: usize) -> Vec<(f64, f64)> {
    if points.len() <= max_points || max_points < 2 {
        return points.to_vec();
    }
    let step = points.len().div_ceil(max_points);
    let mut out: Vec<(f64, f64)> = points.iter().step_by(step).copied().collect();
    if let Some(last) = points.last()
        && out.last() != Some(last)
    {
        out.push(*last);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_a_png_with_log_and_linear_panels() {
        let dir = std::env::temp_dir().join(format!("a1leg-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let pts: Vec<(f64, f64)> = (0..200)
            .map(|i| (i as f64 * 0.01, (-(i as f64) * 0.02).exp()))
            .collect();
        let path = dir.join("chart.png");
        line_chart(
            &path,
            "decay",
            "t (s)",
            "x",
            &[Series::new("e^-2t", pts.clone())],
            true,
        )
        .unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        let grid = dir.join("grid.png");
        let p = Panel::new("a", "t", "y").with(Series::new("one", pts.clone()).dashed());
        panels(&grid, "two panels", &[p.clone(), p.log_y()], 2, (800, 400)).unwrap();
        assert!(std::fs::metadata(&grid).unwrap().len() > 1000);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn decimation_keeps_the_ends() {
        let pts: Vec<(f64, f64)> = (0..1001).map(|i| (i as f64, 0.0)).collect();
        let d = decimate(&pts, 100);
        assert!(d.len() <= 102);
        assert_eq!(d[0], pts[0]);
        assert_eq!(*d.last().unwrap(), pts[1000]);
    }
}
