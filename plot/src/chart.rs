//! A small description of a figure (panels stacked vertically, each with its series) and the one
//! renderer that draws it, to PNG and to SVG alike.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow};
use plotters::coord::Shift;
use plotters::coord::ranged1d::{Ranged, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

/// The font family every text uses; [`super::register_font`] binds it to the shipped TTF.
pub const FONT: &str = "sans-serif";

/// Okabe–Ito colours: distinguishable with the common colour-vision deficiencies.
pub const BLUE: RGBColor = RGBColor(0, 114, 178);
pub const VERMILLION: RGBColor = RGBColor(213, 94, 0);
pub const GREEN: RGBColor = RGBColor(0, 158, 115);
pub const PURPLE: RGBColor = RGBColor(204, 121, 167);
pub const ORANGE: RGBColor = RGBColor(230, 159, 0);
pub const SKY: RGBColor = RGBColor(86, 180, 233);
pub const GREY: RGBColor = RGBColor(150, 150, 150);
pub const INK: RGBColor = RGBColor(0, 0, 0);

/// The `i`-th colour of the palette, cycling.
pub fn colour(i: usize) -> RGBColor {
    [BLUE, VERMILLION, GREEN, PURPLE, ORANGE, SKY][i % 6]
}

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Style {
    Line,
    Dashed,
    /// Filled circles of this radius.
    Points(u32),
    /// A vertical line from 0 to each point, with a dot on top.
    Stems,
}

#[derive(Debug, Clone)]
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub style: Style,
    pub colour: RGBColor,
    /// Text written beside individual points (same length as `points`, or empty): above
    /// the point, or below it with `labels_below`; to its left in the right third of the panel.
    pub point_labels: Vec<String>,
    pub labels_below: bool,
}

impl Series {
    pub fn new(label: impl Into<String>, points: Vec<(f64, f64)>, style: Style, colour: RGBColor) -> Self {
        Self { label: label.into(), points, style, colour, point_labels: Vec::new(), labels_below: false }
    }
}

#[derive(Debug, Clone)]
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub y_log: bool,
    /// Pad the x range too (scatter plots), not only y.
    pub x_pad: bool,
    /// A fixed x range instead of the data's.
    pub x_range: Option<(f64, f64)>,
    /// Lines of text at the top left of the plotting area (bottom left with `notes_below`).
    pub notes: Vec<String>,
    pub notes_below: bool,
    pub legend: SeriesLabelPosition,
}

impl Panel {
    pub fn new(title: impl Into<String>, x_label: impl Into<String>, y_label: impl Into<String>) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series: Vec::new(),
            y_log: false,
            x_pad: false,
            x_range: None,
            notes: Vec::new(),
            notes_below: false,
            legend: SeriesLabelPosition::UpperRight,
        }
    }
    pub fn with(mut self, s: Series) -> Self {
        self.series.push(s);
        self
    }
    pub fn note(mut self, text: impl Into<String>) -> Self {
        self.notes.push(text.into());
        self
    }
    pub fn legend_at(mut self, at: SeriesLabelPosition) -> Self {
        self.legend = at;
        self
    }
}

/// One figure: a title over panels stacked vertically; saved as `name.png` and `name.svg`.
#[derive(Debug, Clone)]
pub struct Figure {
    pub name: String,
    pub title: String,
    pub panels: Vec<Panel>,
}

impl Figure {
    /// 1200 pixels wide; 700 high for up to two panels, 330 more for each further one.
    pub fn size(&self) -> (u32, u32) {
        (1200, 700 + 330 * self.panels.len().saturating_sub(2) as u32)
    }

    /// Writes `dir/name.png` and `dir/name.svg`; returns both paths.
    pub fn save(&self, dir: &Path) -> Result<Vec<PathBuf>> {
        super::register_font();
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let png = dir.join(format!("{}.png", self.name));
        let svg = dir.join(format!("{}.svg", self.name));
        let size = self.size();
        let mut rgb = vec![0u8; 3 * size.0 as usize * size.1 as usize];
        self.draw(BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area(), Joins::Segments)
            .with_context(|| format!("drawing {}", png.display()))?;
        sim::files::write_atomic(&png, |w| write_png(w, size, &rgb))?;
        let mut text = String::new();
        self.draw(SVGBackend::with_string(&mut text, size).into_drawing_area(), Joins::Native)
            .with_context(|| format!("drawing {}", svg.display()))?;
        sim::files::write_atomic(&svg, |w| Ok(w.write_all(text.as_bytes())?))?;
        Ok(vec![png, svg])
    }

    fn draw<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>, joins: Joins) -> Result<()> {
        root.fill(&WHITE).map_err(err)?;
        let body = root.titled(&self.title, (FONT, 30).into_font().color(&INK)).map_err(err)?;
        let areas = body.split_evenly((self.panels.len().max(1), 1));
        for (panel, area) in self.panels.iter().zip(&areas) {
            draw_panel(panel, area, joins)?;
        }
        root.present().map_err(err)?;
        Ok(())
    }
}

/// Writes RGB pixels as a PNG with the best compression and adaptive filtering: about a third
/// of the size of plotters' own encoder for these figures.
fn write_png(out: impl Write, (w, h): (u32, u32), rgb: &[u8]) -> Result<()> {
    let mut e = png::Encoder::new(out, w, h);
    e.set_color(png::ColorType::Rgb);
    e.set_depth(png::BitDepth::Eight);
    e.set_compression(png::Compression::Best);
    e.set_adaptive_filter(png::AdaptiveFilterType::Adaptive);
    let mut writer = e.write_header()?;
    writer.write_image_data(rgb)?;
    writer.finish()?;
    Ok(())
}

/// How wide lines are drawn: as one path (SVG: the renderer joins segments properly) or as
/// separate segments (bitmap: see [`draw_body`]).
/// A pixel position on the backend.
type Px = (i32, i32);

#[derive(Debug, Clone, Copy, PartialEq)]
enum Joins {
    Native,
    Segments,
}

/// The dashes (`on` pixels drawn, `off` pixels skipped, measured along the path) of the pixel
/// path `px`, each split at the path's vertices into straight pieces.
fn dashes(px: &[Px], on: f64, off: f64) -> Vec<(Px, Px)> {
    let mut out = Vec::new();
    let mut phase = 0.0; // distance into the current on+off period
    for w in px.windows(2) {
        let (a, b) = ((w[0].0 as f64, w[0].1 as f64), (w[1].0 as f64, w[1].1 as f64));
        let len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
        let at = |t: f64| {
            (
                (a.0 + (b.0 - a.0) * t / len.max(1e-12)).round() as i32,
                (a.1 + (b.1 - a.1) * t / len.max(1e-12)).round() as i32,
            )
        };
        let mut t = 0.0;
        while t < len {
            let (drawing, left) = if phase < on { (true, on - phase) } else { (false, on + off - phase) };
            let step = left.min(len - t);
            if drawing && step > 0.0 {
                out.push((at(t), at(t + step)));
            }
            t += step;
            phase = (phase + step) % (on + off);
        }
    }
    out
}

fn err(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow!("{e}")
}

/// The finite values of the panel's series on one axis.
fn values(p: &Panel, axis: fn(&(f64, f64)) -> f64, positive: bool) -> impl Iterator<Item = f64> + '_ {
    p.series
        .iter()
        .flat_map(|s| s.points.iter())
        .map(axis)
        .filter(move |v| v.is_finite() && (!positive || *v > 0.0))
}

/// `[lo, hi]` of `vals`, padded by `pad` of the span on each side; never empty.
fn range(vals: impl Iterator<Item = f64>, pad: f64, log: bool) -> (f64, f64) {
    let (lo, hi) = vals.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| (a.min(v), b.max(v)));
    if !lo.is_finite() {
        return if log { (1e-3, 1.0) } else { (0.0, 1.0) };
    }
    if log {
        let (l, h) = (lo.log10(), hi.log10());
        let span = (h - l).max(0.5);
        // plotters labels a log axis from the first power of ten inside it upwards: start the
        // axis at one, so that a range narrower than a decade still gets its 1-2-3-...-9 ticks.
        // (Just below it: plotters finds the power by a rounded-up logarithm.)
        let bottom = 10f64.powf((l - pad * span).floor()) * (1.0 - 1e-9);
        return (bottom, 10f64.powf(h + pad * span));
    }
    let span = hi - lo;
    if span <= f64::EPSILON * hi.abs().max(lo.abs()).max(1e-300) {
        let d = if lo == 0.0 { 1.0 } else { 0.1 * lo.abs() };
        return (lo - d, hi + d);
    }
    (lo - pad * span, hi + pad * span)
}

fn draw_panel<DB: DrawingBackend>(p: &Panel, area: &DrawingArea<DB, Shift>, joins: Joins) -> Result<()> {
    let (x0, x1) = p
        .x_range
        .unwrap_or_else(|| range(values(p, |v| v.0, false), if p.x_pad { 0.06 } else { 0.0 }, false));
    // Stems stand on 0, so a linear axis with stems includes it.
    let stems = !p.y_log && p.series.iter().any(|s| s.style == Style::Stems && !s.points.is_empty());
    let ys = values(p, |v| v.1, p.y_log).chain(stems.then_some(0.0));
    let (y0, y1) = range(ys, if p.y_log { 0.08 } else { 0.06 }, p.y_log);
    let mut b = ChartBuilder::on(area);
    b.caption(&p.title, (FONT, 22).into_font().color(&INK))
        .margin(12)
        .margin_right(28)
        .x_label_area_size(52)
        .y_label_area_size(96);
    if p.y_log {
        let chart = b.build_cartesian_2d(x0..x1, (y0..y1).log_scale()).map_err(err)?;
        draw_body(p, chart, joins)
    } else {
        let chart = b.build_cartesian_2d(x0..x1, y0..y1).map_err(err)?;
        draw_body(p, chart, joins)
    }
}

/// A tick label: plain decimals in the usual range, scientific notation outside it.
pub fn tick(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 {
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        format!("{v:.1e}")
    } else {
        let s = format!("{v:.4}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        if s == "-0" { "0".into() } else { s.to_string() }
    }
}

fn draw_body<'a, DB, Y>(
    p: &Panel,
    mut chart: ChartContext<'a, DB, Cartesian2d<RangedCoordf64, Y>>,
    joins: Joins,
) -> Result<()>
where
    DB: DrawingBackend + 'a,
    Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
{
    chart
        .configure_mesh()
        .x_desc(&p.x_label)
        .y_desc(&p.y_label)
        .x_labels(10)
        // A log axis needs 10 or more for its 2..9 minor labels inside a decade.
        .y_labels(if p.y_log { 12 } else { 8 })
        .x_label_formatter(&|v| tick(*v))
        .y_label_formatter(&|v| tick(*v))
        .label_style((FONT, 17).into_font().color(&INK))
        .axis_desc_style((FONT, 19).into_font().color(&INK))
        .light_line_style(INK.mix(0.04))
        .bold_line_style(INK.mix(0.12))
        .draw()
        .map_err(err)?;
    let y_floor = chart.y_range().start;
    let mut labelled = false;
    for s in &p.series {
        let pts: Vec<(f64, f64)> = s
            .points
            .iter()
            .copied()
            .filter(|(x, y)| x.is_finite() && y.is_finite() && (!p.y_log || *y > 0.0))
            .collect();
        let c = s.colour;
        let legend_style = match s.style {
            Style::Line | Style::Dashed | Style::Stems => c.stroke_width(3),
            Style::Points(_) => c.filled(),
        };
        let anno =
            match (s.style, joins) {
                (Style::Line | Style::Dashed, Joins::Segments) => {
                    // One 2-point path per piece: plotters' bitmap rasteriser joins the segments of a
                    // wide path with unlimited miters, which shoot far out of the plot where a signal
                    // zig-zags from step to step.
                    let px: Vec<Px> = pts.iter().map(|q| chart.backend_coord(q)).collect();
                    let (bx, by) = chart.plotting_area().get_base_pixel();
                    let pieces = if s.style == Style::Dashed {
                        dashes(&px, 9.0, 6.0)
                    } else {
                        px.windows(2).map(|w| (w[0], w[1])).collect()
                    };
                    let area = chart.plotting_area().strip_coord_spec();
                    let style = c.stroke_width(2);
                    for (a, b) in pieces {
                        area.draw(&PathElement::new(vec![(a.0 - bx, a.1 - by), (b.0 - bx, b.1 - by)], style))
                            .map_err(err)?;
                    }
                    chart.draw_series(std::iter::empty::<PathElement<(f64, f64)>>()).map_err(err)?
                }
                (Style::Line, Joins::Native) => {
                    chart.draw_series(LineSeries::new(pts.clone(), c.stroke_width(2))).map_err(err)?
                }
                (Style::Dashed, Joins::Native) => chart
                    .draw_series(DashedLineSeries::new(pts.clone(), 9, 6, c.stroke_width(2)))
                    .map_err(err)?,
                (Style::Points(r), _) => {
                    chart.draw_series(pts.iter().map(|&q| Circle::new(q, r, c.filled()))).map_err(err)?
                }
                (Style::Stems, _) => {
                    let base = if p.y_log { y_floor } else { 0.0 };
                    chart
                        .draw_series(pts.iter().map(|&(x, y)| {
                            PathElement::new(vec![(x, base), (x, y)], c.mix(0.6).stroke_width(1))
                        }))
                        .map_err(err)?;
                    chart.draw_series(pts.iter().map(|&q| Circle::new(q, 2, c.filled()))).map_err(err)?
                }
            };
        if !s.label.is_empty() && !pts.is_empty() {
            labelled = true;
            match s.style {
                Style::Points(_) => {
                    anno.label(&s.label).legend(move |(x, y)| Circle::new((x + 10, y), 6, legend_style))
                }
                _ => anno
                    .label(&s.label)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], legend_style)),
            };
        }
        if !s.point_labels.is_empty() {
            let (xs, xe) = (chart.x_range().start, chart.x_range().end);
            let right = xs + 0.67 * (xe - xs);
            let font = (FONT, 15).into_font().color(&c);
            let (dy, v) = if s.labels_below { (10, VPos::Top) } else { (-10, VPos::Bottom) };
            chart
                .draw_series(s.points.iter().zip(&s.point_labels).filter(|(_, l)| !l.is_empty()).map(
                    |(&q, l)| {
                        let (dx, h) = if q.0 > right { (-9, HPos::Right) } else { (9, HPos::Left) };
                        EmptyElement::at(q) + Text::new(l.clone(), (dx, dy), font.clone().pos(Pos::new(h, v)))
                    },
                ))
                .map_err(err)?;
        }
    }
    if labelled {
        chart
            .configure_series_labels()
            .position(p.legend.clone())
            .margin(12)
            .label_font((FONT, 18).into_font().color(&INK))
            .background_style(WHITE.mix(0.85))
            .border_style(INK.mix(0.5))
            .draw()
            .map_err(err)?;
    }
    let pixels = chart.plotting_area().strip_coord_spec();
    let h = 10 + 24 * p.notes.len() as i32;
    let top = if p.notes_below { pixels.dim_in_pixel().1 as i32 - h - 6 } else { 6 };
    if let Some(widest) = p.notes.iter().map(|l| l.chars().count()).max() {
        let w = 20 + 10 * widest as i32;
        pixels.draw(&Rectangle::new([(8, top), (8 + w, top + h)], WHITE.mix(0.85).filled())).map_err(err)?;
    }
    for (i, line) in p.notes.iter().enumerate() {
        pixels
            .draw(&Text::new(line.clone(), (14, top + 4 + 24 * i as i32), (FONT, 18).into_font().color(&INK)))
            .map_err(err)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_are_never_empty_and_pad_as_asked() {
        assert_eq!(range([2.0, 2.0].into_iter(), 0.1, false), (1.8, 2.2));
        assert_eq!(range([0.0].into_iter(), 0.1, false), (-1.0, 1.0));
        assert_eq!(range(std::iter::empty(), 0.1, false), (0.0, 1.0));
        assert_eq!(range([0.0, 10.0].into_iter(), 0.1, false), (-1.0, 11.0));
        let (lo, hi) = range([1e-3, 1e-1].into_iter(), 0.0, true);
        assert!((lo - 1e-3).abs() < 1e-12 && (hi - 1e-1).abs() < 1e-12);
    }

    #[test]
    fn dashes_alternate_along_the_path_across_vertices() {
        // 20 px right then 20 px down, dashes of 9 on and 6 off: the second dash bends round the
        // corner, so it is two pieces.
        let d = dashes(&[(0, 0), (20, 0), (20, 20)], 9.0, 6.0);
        assert_eq!(d, [((0, 0), (9, 0)), ((15, 0), (20, 0)), ((20, 0), (20, 4)), ((20, 10), (20, 19))]);
        assert!(dashes(&[(5, 5)], 9.0, 6.0).is_empty());
        assert_eq!(dashes(&[(0, 0), (0, 0), (5, 0)], 9.0, 6.0), [((0, 0), (5, 0))]);
    }

    #[test]
    fn a_narrow_log_range_still_holds_a_labelled_power_of_ten() {
        // plotters labels a log axis from 10^ceil(log10(start)) upwards.
        for (lo, hi) in [(0.0016, 0.0041), (0.02, 0.03), (3.0, 700.0)] {
            let (a, b) = range([lo, hi].into_iter(), 0.08, true);
            let first = 10f64.powf(a.log10().ceil());
            assert!(a <= lo && hi <= b, "{lo}..{hi} -> {a}..{b}");
            assert!(first <= lo, "{lo}..{hi}: first labelled power {first} is above the data");
        }
    }

    #[test]
    fn ticks_are_short() {
        assert_eq!(tick(0.5), "0.5");
        assert_eq!(tick(1500.0), "1500");
        assert_eq!(tick(0.0022), "0.0022");
        assert_eq!(tick(2.5e-5), "2.5e-5");
        assert_eq!(tick(-0.00001), "-1.0e-5");
    }
}
