//! `etcnet sweep`: one CSV row per grid point, each agreeing with a direct `simulate` of that
//! point; the Pareto column agreeing with `pareto_front`, with neither diverged nor deadlocked
//! points on it; every point of the front named in the plot; bad grids refused before any run.

use crate::common::{etcnet_output, tmp_dir};

use proto::{Override, Pattern, Scenario};
use sim::simulate::simulate;
use sim::summary::Figures;
use sim::sweep::{Outcome, pareto_front};

fn direct(sets: &[String], pattern: Pattern) -> Figures {
    let o: Vec<Override> = sets.iter().map(|s| s.parse().unwrap()).collect();
    Figures::of(&simulate(&Scenario::load("paper", &o).unwrap(), pattern))
}

#[test]
fn each_row_is_a_direct_simulate_of_its_point() {
    let out = tmp_dir("rows").join("out");
    let o = etcnet_output(&[
        "sweep",
        "--set",
        "steps=250",
        "--pattern",
        "networked",
        "--grid",
        "trigger.gamma=0,2.85",
        "--grid",
        "trigger.kmax=2,5,none",
        // gamma_a = 50 makes the points that trigger often diverge: see the diverged column.
        // kmax = none deadlocks from rest (one event) in the networked pattern.
        "--grid",
        "action.gamma_a=0.28,50",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut r = csv::Reader::from_path(out.join("sweep.csv")).unwrap();
    let head: Vec<String> = r.headers().unwrap().iter().map(String::from).collect();
    assert_eq!(
        head,
        [
            "trigger.gamma",
            "trigger.kmax",
            "action.gamma_a",
            "events",
            "trigger_rate",
            "mste",
            "diverged",
            "deadlocked",
            "pareto"
        ]
    );
    let rows: Vec<csv::StringRecord> = r.records().map(Result::unwrap).collect();
    assert_eq!(rows.len(), 2 * 3 * 2, "one row per grid point");
    let mut points = Vec::new();
    let mut outcomes = Vec::new();
    for gamma in ["0", "2.85"] {
        for kmax in ["2", "5", "none"] {
            for ga in ["0.28", "50"] {
                points.push([gamma, kmax, ga]);
            }
        }
    }
    for (row, p) in rows.iter().zip(&points) {
        assert_eq!(&row.iter().take(3).collect::<Vec<_>>(), p, "first axis slowest");
        let sets = vec![
            "steps=250".to_string(),
            format!("trigger.gamma={}", p[0]),
            format!("trigger.kmax={}", p[1]),
            format!("action.gamma_a={}", p[2]),
        ];
        let f = direct(&sets, Pattern::Networked);
        assert_eq!(row[3].parse::<u64>().unwrap(), f.events, "events of {p:?}");
        assert_eq!(row[4].parse::<f64>().unwrap(), f.trigger_rate, "trigger rate of {p:?}");
        assert_eq!(row[5].parse::<f64>().unwrap(), f.mste, "MSTE of {p:?}");
        assert_eq!(&row[6], if f.diverged.is_some() { "1" } else { "0" }, "diverged of {p:?}");
        let deadlocked = f.diverged.is_none() && f.events == 1;
        assert_eq!(&row[7], if deadlocked { "1" } else { "0" }, "deadlocked of {p:?}");
        outcomes.push(Outcome {
            rate: f.trigger_rate,
            mste: f.mste,
            diverged: f.diverged.is_some(),
            deadlocked,
        });
    }
    let front: Vec<&str> = rows.iter().map(|r| &r[8]).collect();
    let want: Vec<&str> = pareto_front(&outcomes).into_iter().map(|b| if b { "1" } else { "0" }).collect();
    assert_eq!(front, want);
    assert!(front.contains(&"1"));
    // The grid was chosen so that some points diverge, some deadlock, and none of those is on
    // the front, although a deadlocked point has the lowest trigger rate of all.
    assert!(rows.iter().any(|r| &r[6] == "1"), "some point diverges");
    assert!(rows.iter().all(|r| !(&r[6] == "1" && &r[8] == "1")));
    let deadlocked = rows.iter().filter(|r| &r[7] == "1").count();
    assert!(deadlocked > 0, "some point deadlocks");
    assert!(rows.iter().all(|r| !(&r[7] == "1" && &r[8] == "1")));
    let lowest =
        rows.iter().min_by(|a, b| a[4].parse::<f64>().unwrap().total_cmp(&b[4].parse().unwrap())).unwrap();
    assert_eq!(&lowest[7], "1", "the lowest rate is a deadlocked point's");

    let png = std::fs::read(out.join("pareto.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert_eq!(&png[12..16], b"IHDR");
    assert_eq!(
        (
            u32::from_be_bytes(png[16..20].try_into().unwrap()),
            u32::from_be_bytes(png[20..24].try_into().unwrap())
        ),
        (1200, 700)
    );
    let svg = std::fs::read_to_string(out.join("pareto.svg")).unwrap();
    assert!(svg.trim_start().starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
    for t in [
        "paper (this scheme): 51.2 %, 0.0022",
        "paper [44]: 60.4 %, 0.0028",
        "Pareto front",
        "trigger rate (%)",
        "MSTE (log scale)",
        &format!("deadlocked: only the event at k = 0 ({deadlocked})"),
    ] {
        assert!(svg.contains(t), "pareto.svg lacks `{t}`");
    }
    // Every point on the front is named in the plot, beside it or in a numbered legend entry.
    for (row, p) in rows.iter().zip(&points) {
        let label = format!("gamma={} kmax={} gamma_a={}", p[0], p[1], p[2]);
        assert_eq!(
            svg.contains(&label),
            &row[8] == "1",
            "`{label}` is named in pareto.svg exactly when it is on the front"
        );
    }
    // The stdout table lists exactly the front.
    let table = String::from_utf8_lossy(&o.stdout);
    let on = front.iter().filter(|f| **f == "1").count();
    assert!(
        table.contains(&format!("{} points, ", rows.len()))
            && table.contains(&format!("{deadlocked} deadlocked (one event)"))
            && table.contains(&format!("{on} on the Pareto front")),
        "{table}"
    );
}

#[test]
fn a_bad_grid_fails_before_running_with_exit_2() {
    for (grid, named) in [
        ("trigger.gama=0,1", "`trigger.gama`"),
        ("trigger.gamma=0,-1", "grid point trigger.gamma=-1"),
        ("trigger.kmax=2,zero", "`trigger.kmax`"),
        ("steps.x=1", "steps.x"),
        ("trigger.gamma", "KEY=V1,V2"),
        ("trigger.gamma=0,,1", "empty"),
    ] {
        let out = tmp_dir("bad").join("out");
        let o =
            etcnet_output(&["sweep", "--set", "steps=50", "--grid", grid, "--out", out.to_str().unwrap()]);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{grid}: {e}");
        assert!(e.contains(named), "{grid}: {e}");
        assert!(!e.contains("panicked"), "{grid}: {e}");
        assert!(!out.exists(), "{grid}: nothing written");
    }
    let o = etcnet_output(&[
        "sweep",
        "--grid",
        "trigger.a=1",
        "--grid",
        "trigger.a=2",
        "--out",
        tmp_dir("dup").join("o").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("given twice"));
}

#[test]
fn a_marked_scenario_is_measured_and_drawn_and_a_bad_one_refused() {
    let out = tmp_dir("mark").join("out");
    let o = etcnet_output(&[
        "sweep",
        "--set",
        "steps=200",
        "--pattern",
        "networked",
        "--grid",
        "trigger.kmax=3,5",
        "--mark",
        "paper_watch",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let f = Figures::of(&simulate(&Scenario::load("paper_watch", &[]).unwrap(), Pattern::Networked));
    let label = format!("paper_watch: {:.1} %, {:.4}", 100.0 * f.trigger_rate, f.mste);
    let svg = std::fs::read_to_string(out.join("pareto.svg")).unwrap();
    assert!(svg.contains(&label), "no `{label}` in the plot");
    assert!(svg.contains("named runs (measured)"));
    let bad = tmp_dir("mark-bad").join("out");
    let o = etcnet_output(&[
        "sweep",
        "--grid",
        "trigger.kmax=3",
        "--mark",
        "no_such",
        "--out",
        bad.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("unknown scenario `no_such`"));
    assert!(!bad.join("sweep.csv").exists(), "a refused sweep writes nothing");
}
