//! The figures: written as real PNG and SVG files of the stated size, with their series drawn
//! and their legends present; `etcnet plot` as a user meets it.

use crate::common::{scenario, tmp_dir};
use std::path::Path;
use std::process::Command;

use proto::Pattern;
use sim::simulate::simulate;

/// The width and height a PNG's IHDR states, after checking the signature.
fn png_size(bytes: &[u8]) -> (u32, u32) {
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
    assert_eq!(&bytes[12..16], b"IHDR", "first chunk is IHDR");
    let be = |i: usize| u32::from_be_bytes(bytes[i..i + 4].try_into().unwrap());
    (be(16), be(20))
}

/// Decodes a PNG to RGB pixels.
fn pixels(path: &Path) -> (u32, u32, Vec<[u8; 3]>) {
    let mut r = png::Decoder::new(std::fs::File::open(path).unwrap()).read_info().unwrap();
    let mut buf = vec![0; r.output_buffer_size()];
    let info = r.next_frame(&mut buf).unwrap();
    let ch = info.color_type.samples();
    let px = buf[..info.buffer_size()].chunks(ch).map(|c| [c[0], c[1], c[2]]).collect();
    (info.width, info.height, px)
}

fn svg(path: &Path) -> String {
    let text = std::fs::read_to_string(path).unwrap();
    let head = text.trim_start();
    assert!(
        head.starts_with("<svg") || head.starts_with("<?xml"),
        "{}: starts `{}`",
        path.display(),
        &head[..40.min(head.len())]
    );
    assert!(text.trim_end().ends_with("</svg>"), "{} is not closed", path.display());
    // Balanced elements: every opened <text> is closed.
    assert_eq!(text.matches("<text").count(), text.matches("</text>").count(), "{}", path.display());
    text
}

const BLUE: [u8; 3] = [0, 114, 178];
const VERMILLION: [u8; 3] = [213, 94, 0];

#[test]
fn figures_2_to_7_are_valid_png_and_svg_with_their_legends() {
    let dir = tmp_dir("figs");
    let run = simulate(&scenario("paper", &["steps=400", "trigger.kmax=5"]), Pattern::Centralized);
    let files = plot::figures(&run.records, &dir).unwrap();
    let names: Vec<String> =
        files.iter().map(|f| f.file_name().unwrap().to_string_lossy().into_owned()).collect();
    let want: Vec<String> = (2..=7).flat_map(|i| [format!("fig{i}.png"), format!("fig{i}.svg")]).collect();
    assert_eq!(names, want);
    for f in files.iter().filter(|f| f.extension().unwrap() == "png") {
        assert_eq!(png_size(&std::fs::read(f).unwrap()), (1200, 700), "{}", f.display());
        let (_, _, px) = pixels(f);
        // The first series of every figure is drawn in blue; the background is white.
        let blue = px.iter().filter(|p| **p == BLUE).count();
        assert!(blue > 500, "{}: {blue} blue pixels", f.display());
        assert!(px.iter().filter(|p| **p == [255, 255, 255]).count() > px.len() / 2, "{}", f.display());
    }
    let legends = [
        ("fig2", &["y(k)", "yd(k)", "z1(k)", "MSTE = "][..]),
        ("fig3", &["x1(k)", "xhat1(k)", "x2(k)", "xhat2(k)"][..]),
        ("fig4", &["events in 400 steps", "event instant k_s"][..]),
        ("fig5", &["u(k)", "J(k)"][..]),
        ("fig6", &["|Theta_1(k)|", "|Theta_2(k)|"][..]),
        ("fig7", &["|Wc(k)|", "|Wa(k)|"][..]),
    ];
    for (fig, texts) in legends {
        let s = svg(&dir.join(format!("{fig}.svg")));
        for t in texts {
            assert!(s.contains(t), "{fig}.svg lacks `{t}`");
        }
    }
}

#[test]
fn figure_4_shows_the_intervals_of_the_trace() {
    // With kmax = 5 no interval exceeds 5; the figure's note states the mean and maximum of
    // the intervals between the trace's events.
    let dir = tmp_dir("fig4");
    let run = simulate(&scenario("paper", &["steps=300", "trigger.kmax=5"]), Pattern::Networked);
    let ks: Vec<u64> = run.records.iter().filter(|r| r.event).map(|r| r.k).collect();
    let gaps: Vec<u64> = ks.windows(2).map(|w| w[1] - w[0]).collect();
    let max = *gaps.iter().max().unwrap();
    assert!(max <= 5);
    let mean = gaps.iter().sum::<u64>() as f64 / gaps.len() as f64;
    plot::figures(&run.records, &dir).unwrap();
    let s = svg(&dir.join("fig4.svg"));
    assert!(s.contains(&format!("interval: mean {mean:.1}, max {max} steps")), "fig4 note");
    assert!(s.contains(&format!("{} events in 300 steps", ks.len())));
}

#[test]
fn plot_compares_two_traces_into_figures_8_and_9() {
    let dir = tmp_dir("compare");
    let (a, b) = (dir.join("a.csv"), dir.join("b.csv"));
    let ra = simulate(&scenario("paper", &["steps=300", "trigger.kmax=4"]), Pattern::Networked);
    let rb = simulate(
        &scenario("paper", &["steps=300", "trigger.kmax=4", "critic.enabled=false"]),
        Pattern::Networked,
    );
    sim::trace::write_file(&a, 2, &ra.records).unwrap();
    sim::trace::write_file(&b, 2, &rb.records).unwrap();
    let out = dir.join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_etcnet"))
        .args(["plot", a.to_str().unwrap(), "--compare", b.to_str().unwrap()])
        .args([
            "--labels",
            "this scheme,stand-in for [44] (critic off, J = 0)",
            "--out",
            out.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let listed = String::from_utf8_lossy(&o.stdout);
    assert_eq!(listed.lines().count(), 16, "{listed}");
    for fig in ["fig8", "fig9"] {
        let png = out.join(format!("{fig}.png"));
        assert_eq!(png_size(&std::fs::read(&png).unwrap()), (1200, 700));
        let (_, _, px) = pixels(&png);
        assert!(px.iter().filter(|p| **p == BLUE).count() > 300, "{fig}: run A drawn");
        assert!(px.iter().filter(|p| **p == VERMILLION).count() > 300, "{fig}: run B drawn");
        let s = svg(&out.join(format!("{fig}.svg")));
        assert!(
            s.contains("this scheme") && s.contains("stand-in for [44] (critic off, J = 0)"),
            "{fig} legend"
        );
    }
    // Figure 9's legend states each run's total, which is the trace's event count.
    let s = svg(&out.join("fig9.svg"));
    for r in [&ra, &rb] {
        let events = r.records.iter().filter(|r| r.event).count();
        assert!(s.contains(&format!("({events} events in 300 steps)")), "fig9 total {events}");
    }
    // Figure 8's legend states each run's MSTE.
    let s = svg(&out.join("fig8.svg"));
    let mste = ra.records.iter().map(|r| r.z1 * r.z1).sum::<f64>() / 300.0;
    assert!(s.contains(&format!("this scheme (MSTE {mste:.6})")));
}

#[test]
fn plot_refuses_bad_input_with_exit_2() {
    let dir = tmp_dir("bad");
    let etcnet = |args: &[&str]| Command::new(env!("CARGO_BIN_EXE_etcnet")).args(args).output().unwrap();
    let out = dir.join("out");
    let o = etcnet(&["plot", dir.join("missing.csv").to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("missing.csv"));
    let foreign = dir.join("foreign.csv");
    std::fs::write(&foreign, "a,b\n1,2\n").unwrap();
    let o = etcnet(&["plot", foreign.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("not an etcnet trace"));
    let t = dir.join("t.csv");
    let run = simulate(&scenario("paper", &["steps=20"]), Pattern::Centralized);
    sim::trace::write_file(&t, 2, &run.records).unwrap();
    let o = etcnet(&[
        "plot",
        t.to_str().unwrap(),
        "--compare",
        t.to_str().unwrap(),
        "--labels",
        "only one",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--labels"));
    assert!(!out.exists(), "nothing is drawn on bad input");
}

#[test]
fn sim_plots_draw_the_event_triggered_run() {
    let dir = tmp_dir("simplots");
    let o = Command::new(env!("CARGO_BIN_EXE_etcnet"))
        .args(["sim", "--set", "steps=200", "--plots", dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = svg(&dir.join("fig2.svg"));
    assert!(s.contains("scenario paper, centralized"), "title names the run");
    assert_eq!(png_size(&std::fs::read(dir.join("fig7.png")).unwrap()), (1200, 700));
}

#[test]
fn a_zigzag_stays_inside_its_plot() {
    // A signal that flips every step (as z1 and u do under the paper's parameters). Drawn as one
    // wide path, plotters' bitmap rasteriser would join its segments with miters reaching far
    // outside the plot, into the title and the axis labels.
    use plot::{Figure, Panel, Series, Style};
    let dir = tmp_dir("zigzag");
    let zz: Vec<(f64, f64)> = (0..3000).map(|k| (k as f64, if k % 2 == 0 { 0.0 } else { 1.0 })).collect();
    let fig = Figure {
        name: "zz".into(),
        title: "zigzag".into(),
        panels: vec![
            Panel::new("line", "k", "v").with(Series::new(
                "solid",
                zz.clone(),
                Style::Line,
                plotters::style::RGBColor(0, 114, 178),
            )),
            Panel::new("dashed", "k", "v").with(Series::new(
                "dashed",
                zz,
                Style::Dashed,
                plotters::style::RGBColor(0, 114, 178),
            )),
        ],
    };
    fig.save(&dir).unwrap();
    let (w, h, px) = pixels(&dir.join("zz.png"));
    let blue_rows: Vec<u32> = (0..h).filter(|y| (0..w).any(|x| px[(y * w + x) as usize] == BLUE)).collect();
    assert!(!blue_rows.is_empty());
    // The figure title band (top 40 rows), the panels' captions and the x axis labels stay clear.
    assert!(blue_rows.iter().all(|&y| y >= 40), "blue in the title band: row {}", blue_rows[0]);
    let blue_cols: Vec<u32> = (0..w).filter(|x| (0..h).any(|y| px[(y * w + x) as usize] == BLUE)).collect();
    // The y labels occupy the left 96 px of each panel; the plot starts to their right.
    assert!(blue_cols.iter().all(|&x| x >= 96), "blue left of the plot: column {}", blue_cols[0]);
    // Each panel's own band: the solid line stays in the top half's plot, the dashed one in the
    // bottom half's, with no pixel of either in the 30 rows around the boundary.
    assert!(
        blue_rows.iter().all(|&y| !(h / 2 - 15..h / 2 + 15).contains(&y)),
        "blue across the panel boundary"
    );
}
