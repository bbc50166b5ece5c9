//! A small SVG plotter for the run report: line plots over time (axes, ticks, legend, shaded
//! windows) and operating-point maps (a filled map with iso-lines, its boundary curve, and
//! scatter points). Output is plain SVG text, deterministic to the byte (fixed decimals), with no
//! script and no external reference.

use std::fmt::Write as _;

use crate::report::xml_escape;

/// Plot width, px.
pub const WIDTH: f64 = 900.0;
/// Plot height, px.
pub const HEIGHT: f64 = 300.0;
const LEFT: f64 = 70.0;
const RIGHT: f64 = 170.0;
const TOP: f64 = 28.0;
const BOTTOM: f64 = 42.0;

/// One axis: its label and its range.
#[derive(Clone, Debug)]
pub struct Axis {
    /// Label with the unit, e.g. `speed [km/h]`.
    pub label: String,
    /// Lower end.
    pub min: f64,
    /// Upper end.
    pub max: f64,
}

impl Axis {
    /// An axis spanning the finite values of `values` (with 5 % margin), or 0..1 when none.
    pub fn fit<'a>(label: &str, values: impl IntoIterator<Item = &'a f64>) -> Axis {
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for v in values.into_iter().filter(|v| v.is_finite()) {
            lo = lo.min(*v);
            hi = hi.max(*v);
        }
        if !lo.is_finite() {
            (lo, hi) = (0.0, 1.0);
        }
        if hi - lo < 1e-9 {
            (lo, hi) = (lo - 0.5, hi + 0.5);
        }
        let pad = 0.05 * (hi - lo);
        Axis {
            label: label.to_string(),
            min: lo - pad,
            max: hi + pad,
        }
    }
}

/// About `target` round tick values (1, 2, 5 x 10^k steps) inside `min..=max`.
pub fn nice_ticks(min: f64, max: f64, target: usize) -> Vec<f64> {
    if !(min.is_finite() && max.is_finite()) || max <= min {
        return Vec::new();
    }
    let raw = (max - min) / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let first = (min / step).ceil() as i64;
    let last = (max / step).floor() as i64;
    (first..=last).map(|i| i as f64 * step).collect()
}

fn tick_label(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if a >= 100.0 || (a >= 1.0 && (v - v.round()).abs() < 1e-9) {
        format!("{v:.0}")
    } else if a >= 1.0 {
        format!("{v:.1}")
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// A line on a plot.
#[derive(Clone, Debug)]
pub struct Series {
    /// Legend text.
    pub name: String,
    /// CSS colour.
    pub color: &'static str,
    /// Points (x, y); a non-finite y breaks the line.
    pub points: Vec<(f64, f64)>,
    /// Dashed line (limits, targets).
    pub dashed: bool,
}

/// A shaded x window (a fault's time window).
#[derive(Clone, Debug)]
pub struct Band {
    /// Start.
    pub from: f64,
    /// End.
    pub to: f64,
    /// Shown at its top.
    pub label: String,
}

/// Reduces `points` to at most about `max` points by keeping each bucket's minimum and maximum
/// (in x order), so peaks survive.
pub fn decimate(points: &[(f64, f64)], max: usize) -> Vec<(f64, f64)> {
    if points.len() <= max || max < 4 {
        return points.to_vec();
    }
    let per = points.len().div_ceil(max / 2);
    let mut out = Vec::with_capacity(max + 2);
    for chunk in points.chunks(per) {
        let finite = chunk.iter().filter(|p| p.1.is_finite());
        let lo = finite.clone().min_by(|a, b| a.1.total_cmp(&b.1));
        let hi = finite.max_by(|a, b| a.1.total_cmp(&b.1));
        match (lo, hi) {
            (Some(l), Some(h)) if l.0 <= h.0 => out.extend([*l, *h]),
            (Some(l), Some(h)) => out.extend([*h, *l]),
            _ => out.push((chunk[0].0, f64::NAN)),
        }
    }
    out.dedup_by(|a, b| a.0 == b.0 && a.1 == b.1);
    out
}

struct Frame {
    x: Axis,
    y: Axis,
}

impl Frame {
    fn px(&self, x: f64) -> f64 {
        LEFT + (x - self.x.min) / (self.x.max - self.x.min) * (WIDTH - LEFT - RIGHT)
    }
    fn py(&self, y: f64) -> f64 {
        HEIGHT - BOTTOM - (y - self.y.min) / (self.y.max - self.y.min) * (HEIGHT - TOP - BOTTOM)
    }
    fn open(&self, o: &mut String, title: &str) {
        let _ = write!(
            o,
            "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{WIDTH:.0}\" height=\"{HEIGHT:.0}\" \
             viewBox=\"0 0 {WIDTH:.0} {HEIGHT:.0}\" font-family=\"sans-serif\" font-size=\"11\">\
             <title>{t}</title><rect width=\"100%\" height=\"100%\" fill=\"white\"/>\
             <text x=\"{LEFT:.0}\" y=\"17\" font-size=\"13\" font-weight=\"bold\">{t}</text>",
            t = xml_escape(title)
        );
    }
    fn clip(&self, o: &mut String, id: &str) {
        let _ = write!(
            o,
            "<clipPath id=\"{id}\"><rect x=\"{LEFT:.0}\" y=\"{TOP:.0}\" width=\"{:.0}\" height=\"{:.0}\"/></clipPath>",
            WIDTH - LEFT - RIGHT,
            HEIGHT - TOP - BOTTOM
        );
    }
    fn axes(&self, o: &mut String) {
        let (x0, x1) = (LEFT, WIDTH - RIGHT);
        let (y0, y1) = (HEIGHT - BOTTOM, TOP);
        for t in nice_ticks(self.x.min, self.x.max, 8) {
            let x = self.px(t);
            let _ = write!(
                o,
                "<line x1=\"{x:.1}\" y1=\"{y1:.1}\" x2=\"{x:.1}\" y2=\"{y0:.1}\" stroke=\"#ddd\"/>\
                 <text x=\"{x:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
                y0 + 14.0,
                tick_label(t)
            );
        }
        for t in nice_ticks(self.y.min, self.y.max, 5) {
            let y = self.py(t);
            let _ = write!(
                o,
                "<line x1=\"{x0:.1}\" y1=\"{y:.1}\" x2=\"{x1:.1}\" y2=\"{y:.1}\" stroke=\"#ddd\"/>\
                 <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>",
                x0 - 5.0,
                y + 4.0,
                tick_label(t)
            );
        }
        let _ = write!(
            o,
            "<rect x=\"{x0:.1}\" y=\"{y1:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"none\" stroke=\"#333\"/>\
             <text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>\
             <text transform=\"translate(16 {:.1}) rotate(-90)\" text-anchor=\"middle\">{}</text>",
            x1 - x0,
            y0 - y1,
            (x0 + x1) / 2.0,
            HEIGHT - 8.0,
            xml_escape(&self.x.label),
            (y0 + y1) / 2.0,
            xml_escape(&self.y.label)
        );
    }
    fn polyline(&self, o: &mut String, pts: &[(f64, f64)], style: &str) {
        for run in pts.split(|p| !p.1.is_finite() || !p.0.is_finite()) {
            if run.len() < 2 {
                continue;
            }
            o.push_str("<polyline fill=\"none\" ");
            o.push_str(style);
            o.push_str(" points=\"");
            for (i, (x, y)) in run.iter().enumerate() {
                if i > 0 {
                    o.push(' ');
                }
                let _ = write!(o, "{:.1},{:.1}", self.px(*x), self.py(*y));
            }
            o.push_str("\"/>");
        }
    }
}

fn legend(o: &mut String, items: &[(&str, &str, bool)]) {
    let x = WIDTH - RIGHT + 12.0;
    for (i, (name, color, dashed)) in items.iter().enumerate() {
        let y = TOP + 10.0 + 16.0 * i as f64;
        let dash = if *dashed {
            " stroke-dasharray=\"5 3\""
        } else {
            ""
        };
        let _ = write!(
            o,
            "<line x1=\"{x:.1}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\" stroke=\"{color}\" stroke-width=\"2\"{dash}/>\
             <text x=\"{:.1}\" y=\"{:.1}\">{}</text>",
            x + 20.0,
            x + 25.0,
            y + 4.0,
            xml_escape(name)
        );
    }
}

/// A plot of lines over x, with shaded windows.
#[derive(Clone, Debug)]
pub struct LinePlot {
    /// Title.
    pub title: String,
    /// X axis.
    pub x: Axis,
    /// Y axis.
    pub y: Axis,
    /// Lines, drawn in order.
    pub series: Vec<Series>,
    /// Shaded windows.
    pub bands: Vec<Band>,
}

impl LinePlot {
    /// The SVG element; `id` must be unique in the page (it names the clip path).
    pub fn to_svg(&self, id: &str) -> String {
        let f = Frame {
            x: self.x.clone(),
            y: self.y.clone(),
        };
        let mut o = String::new();
        f.open(&mut o, &self.title);
        f.clip(&mut o, id);
        let mut items: Vec<(&str, &str, bool)> = Vec::new();
        for b in &self.bands {
            let (a, z) = (f.px(b.from.max(f.x.min)), f.px(b.to.min(f.x.max)));
            if z <= a {
                continue;
            }
            let _ = write!(
                o,
                "<rect x=\"{a:.1}\" y=\"{TOP:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"#f4a6a6\" fill-opacity=\"0.35\"/>\
                 <text x=\"{:.1}\" y=\"{:.1}\" font-size=\"10\" fill=\"#a33\">{}</text>",
                z - a,
                HEIGHT - TOP - BOTTOM,
                a + 2.0,
                TOP + 11.0,
                xml_escape(&b.label)
            );
        }
        f.axes(&mut o);
        let _ = write!(o, "<g clip-path=\"url(#{id})\">");
        for s in &self.series {
            let dash = if s.dashed {
                " stroke-dasharray=\"5 3\""
            } else {
                ""
            };
            f.polyline(
                &mut o,
                &s.points,
                &format!("stroke=\"{}\" stroke-width=\"1.4\"{dash}", s.color),
            );
            items.push((&s.name, s.color, s.dashed));
        }
        o.push_str("</g>");
        if !self.bands.is_empty() {
            // Bands are fault windows, or the key-offs (`report_html`, label "key off").
            let key_offs = self.bands.iter().filter(|b| b.label == "key off").count();
            let name = match key_offs {
                0 => "fault window",
                n if n == self.bands.len() => "key off",
                _ => "fault window or key off",
            };
            items.push((name, "#f4a6a6", false));
        }
        legend(&mut o, &items);
        o.push_str("</svg>");
        o
    }
}

/// Values on a regular grid over the axes of a [`MapPlot`]; NaN outside the machine's envelope.
#[derive(Clone, Debug)]
pub struct Grid {
    /// Columns (along x).
    pub nx: usize,
    /// Rows (along y).
    pub ny: usize,
    /// Row-major, `values[j * nx + i]` at x_i, y_j (x_0 = axis min, x_{nx-1} = axis max).
    pub values: Vec<f64>,
}

/// An operating-point map: filled bands between `levels`, iso-lines at each level, boundary
/// curves (the torque envelope) and the points the run visited.
#[derive(Clone, Debug)]
pub struct MapPlot {
    /// Title.
    pub title: String,
    /// X axis.
    pub x: Axis,
    /// Y axis.
    pub y: Axis,
    /// The map.
    pub grid: Grid,
    /// Iso-line levels, increasing.
    pub levels: Vec<f64>,
    /// Legend title of the map value, e.g. `BSFC [g/kWh]`.
    pub value_label: String,
    /// Low values are good (BSFC): the good end gets the dark colour either way.
    pub low_is_good: bool,
    /// Envelope curves.
    pub boundary: Vec<Vec<(f64, f64)>>,
    /// Visited operating points.
    pub points: Vec<(f64, f64)>,
}

const RAMP: [(f64, f64, f64); 5] = [
    (253.0, 231.0, 37.0),
    (94.0, 201.0, 98.0),
    (33.0, 145.0, 140.0),
    (59.0, 82.0, 139.0),
    (68.0, 1.0, 84.0),
];

/// Colour of band `k` of `n` (0 = worst, n-1 = best) on a light-to-dark ramp.
fn band_color(k: usize, n: usize) -> String {
    let t = if n <= 1 {
        0.0
    } else {
        k as f64 / (n - 1) as f64
    };
    let s = t * (RAMP.len() - 1) as f64;
    let i = (s.floor() as usize).min(RAMP.len() - 2);
    let u = s - i as f64;
    let (a, b) = (RAMP[i], RAMP[i + 1]);
    let mix = |p: f64, q: f64| (p + (q - p) * u).round() as u8;
    // Lighten for a background: the points must stay visible on top.
    let light = |c: u8| (f64::from(c) * 0.55 + 255.0 * 0.45).round() as u8;
    format!(
        "#{:02x}{:02x}{:02x}",
        light(mix(a.0, b.0)),
        light(mix(a.1, b.1)),
        light(mix(a.2, b.2))
    )
}

impl MapPlot {
    fn band_of(&self, v: f64) -> usize {
        // Band 0..=levels.len(): how many levels v exceeds.
        let above = self.levels.iter().filter(|l| v > **l).count();
        if self.low_is_good {
            self.levels.len() - above
        } else {
            above
        }
    }

    /// The SVG element; `id` must be unique in the page.
    pub fn to_svg(&self, id: &str) -> String {
        let f = Frame {
            x: self.x.clone(),
            y: self.y.clone(),
        };
        let g = &self.grid;
        let n_bands = self.levels.len() + 1;
        let mut o = String::new();
        f.open(&mut o, &self.title);
        f.clip(&mut o, id);
        let dx = (f.x.max - f.x.min) / (g.nx - 1) as f64;
        let dy = (f.y.max - f.y.min) / (g.ny - 1) as f64;
        // Filled bands: one rectangle per run of equal band along a row (cell centred on node).
        let _ = write!(
            o,
            "<g clip-path=\"url(#{id})\" shape-rendering=\"crispEdges\">"
        );
        for j in 0..g.ny {
            let mut i = 0;
            while i < g.nx {
                let v = g.values[j * g.nx + i];
                if !v.is_finite() {
                    i += 1;
                    continue;
                }
                let b = self.band_of(v);
                let start = i;
                while i < g.nx && {
                    let w = g.values[j * g.nx + i];
                    w.is_finite() && self.band_of(w) == b
                } {
                    i += 1;
                }
                let x0 = f.px(f.x.min + (start as f64 - 0.5) * dx);
                let x1 = f.px(f.x.min + (i as f64 - 0.5) * dx);
                let y0 = f.py(f.y.min + (j as f64 + 0.5) * dy);
                let y1 = f.py(f.y.min + (j as f64 - 0.5) * dy);
                let _ = write!(
                    o,
                    "<rect x=\"{x0:.1}\" y=\"{y0:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"{}\"/>",
                    x1 - x0,
                    y1 - y0,
                    band_color(b, n_bands)
                );
            }
        }
        o.push_str("</g>");
        f.axes(&mut o);
        let _ = write!(
            o,
            "<g clip-path=\"url(#{id})\"><path fill=\"none\" stroke=\"#555\" stroke-width=\"0.7\" d=\""
        );
        for level in &self.levels {
            self.iso_segments(&f, *level, dx, dy, &mut o);
        }
        o.push_str("\"/>");
        for b in &self.boundary {
            f.polyline(&mut o, b, "stroke=\"black\" stroke-width=\"2\"");
        }
        o.push_str("<g fill=\"#d62728\" fill-opacity=\"0.55\">");
        for (x, y) in &self.points {
            let _ = write!(
                o,
                "<circle cx=\"{:.1}\" cy=\"{:.1}\" r=\"1.8\"/>",
                f.px(*x),
                f.py(*y)
            );
        }
        o.push_str("</g></g>");
        // Colour key.
        let kx = WIDTH - RIGHT + 12.0;
        let _ = write!(
            o,
            "<text x=\"{kx:.1}\" y=\"{:.1}\">{}</text>",
            TOP + 8.0,
            xml_escape(&self.value_label)
        );
        for (k, level) in self.levels.iter().enumerate() {
            let y = TOP + 16.0 + 15.0 * k as f64;
            let band = if self.low_is_good {
                self.levels.len() - k
            } else {
                k
            };
            let _ = write!(
                o,
                "<rect x=\"{kx:.1}\" y=\"{y:.1}\" width=\"18\" height=\"12\" fill=\"{}\" stroke=\"#555\" stroke-width=\"0.5\"/>\
                 <text x=\"{:.1}\" y=\"{:.1}\">{} {}</text>",
                band_color(band, n_bands),
                kx + 24.0,
                y + 10.0,
                if self.low_is_good { "&lt;=" } else { "&lt;" },
                tick_label(*level)
            );
        }
        let y = TOP + 16.0 + 15.0 * self.levels.len() as f64 + 6.0;
        let _ = write!(
            o,
            "<circle cx=\"{:.1}\" cy=\"{y:.1}\" r=\"3\" fill=\"#d62728\"/><text x=\"{:.1}\" y=\"{:.1}\">run points</text>\
             <line x1=\"{kx:.1}\" y1=\"{:.1}\" x2=\"{:.1}\" y2=\"{:.1}\" stroke=\"black\" stroke-width=\"2\"/><text x=\"{:.1}\" y=\"{:.1}\">envelope</text>",
            kx + 9.0,
            kx + 24.0,
            y + 4.0,
            y + 16.0,
            kx + 18.0,
            y + 16.0,
            kx + 24.0,
            y + 20.0
        );
        o.push_str("</svg>");
        o
    }

    /// Marching squares: the iso-line of `level` as path segments.
    fn iso_segments(&self, f: &Frame, level: f64, dx: f64, dy: f64, o: &mut String) {
        let g = &self.grid;
        let at = |i: usize, j: usize| g.values[j * g.nx + i];
        for j in 0..g.ny - 1 {
            for i in 0..g.nx - 1 {
                let c = [at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)];
                if c.iter().any(|v| !v.is_finite()) {
                    continue;
                }
                let corner = |k: usize| -> (f64, f64) {
                    let (ci, cj) = [(i, j), (i + 1, j), (i + 1, j + 1), (i, j + 1)][k];
                    (f.x.min + ci as f64 * dx, f.y.min + cj as f64 * dy)
                };
                // Crossing points on the four edges (0-1, 1-2, 2-3, 3-0).
                let mut cross: Vec<(f64, f64)> = Vec::with_capacity(4);
                for e in 0..4 {
                    let (a, b) = (e, (e + 1) % 4);
                    let (va, vb) = (c[a], c[b]);
                    if (va > level) != (vb > level) {
                        let u = (level - va) / (vb - va);
                        let (pa, pb) = (corner(a), corner(b));
                        cross.push((pa.0 + u * (pb.0 - pa.0), pa.1 + u * (pb.1 - pa.1)));
                    }
                }
                for pair in cross.chunks(2) {
                    if let [p, q] = pair {
                        let _ = write!(
                            o,
                            "M{:.1} {:.1}L{:.1} {:.1}",
                            f.px(p.0),
                            f.py(p.1),
                            f.px(q.0),
                            f.py(q.1)
                        );
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_inside() {
        let t = nice_ticks(-3.0, 117.0, 6);
        assert_eq!(t, vec![0.0, 20.0, 40.0, 60.0, 80.0, 100.0]);
        assert!(nice_ticks(1.0, 1.0, 5).is_empty());
    }

    #[test]
    fn decimation_keeps_the_peaks() {
        let pts: Vec<(f64, f64)> = (0..10_000)
            .map(|i| (i as f64, if i == 4321 { 99.0 } else { 0.0 }))
            .collect();
        let d = decimate(&pts, 500);
        assert!(d.len() <= 502, "{}", d.len());
        assert!(d.iter().any(|p| p.1 == 99.0));
    }
}
