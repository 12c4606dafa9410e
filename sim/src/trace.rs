//! The per-step trace: `k,y,yd,z1,x1..xn,xhat1..xhatn,u,J,event`, then the weight norms
//! `theta1..thetan,wc,wa`. Numbers are written in Rust's shortest round-trip form, so a trace
//! reads back to the same `f64` values.

use std::io::{Read, Write};

use anyhow::{Context, Result, bail};

/// One step of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    pub k: u64,
    pub y: f64,
    pub yd: f64,
    pub z1: f64,
    /// `x(k)`.
    pub x: Vec<f64>,
    /// `xhat(k)`.
    pub xhat: Vec<f64>,
    pub u: f64,
    /// `J(k)`.
    pub j: f64,
    pub event: bool,
    /// `|Theta_i(k)|`, the observer's weight norms.
    pub theta: Vec<f64>,
    /// `|Wc|` after step `k`.
    pub wc: f64,
    /// `|Wa(k)|`.
    pub wa: f64,
}

/// The header for order `n`.
pub fn header(n: usize) -> Vec<String> {
    let mut h: Vec<String> = ["k", "y", "yd", "z1"].map(String::from).to_vec();
    h.extend((1..=n).map(|i| format!("x{i}")));
    h.extend((1..=n).map(|i| format!("xhat{i}")));
    h.extend(["u", "J", "event"].map(String::from));
    h.extend((1..=n).map(|i| format!("theta{i}")));
    h.extend(["wc", "wa"].map(String::from));
    h
}

/// A trace written one record at a time, so that a run of any length needs no memory for it.
pub struct Writer<W: Write> {
    csv: csv::Writer<W>,
    row: Vec<String>,
}

impl<W: Write> Writer<W> {
    /// Writes the header for order `n`.
    pub fn new(out: W, n: usize) -> Result<Self> {
        let mut csv = csv::Writer::from_writer(out);
        csv.write_record(header(n))?;
        Ok(Self { csv, row: Vec::new() })
    }

    pub fn record(&mut self, r: &Record) -> Result<()> {
        self.row.clear();
        self.row.extend([r.k.to_string(), r.y.to_string(), r.yd.to_string(), r.z1.to_string()]);
        self.row.extend(r.x.iter().chain(&r.xhat).map(f64::to_string));
        self.row.extend([r.u.to_string(), r.j.to_string(), u8::from(r.event).to_string()]);
        self.row.extend(r.theta.iter().map(f64::to_string));
        self.row.extend([r.wc.to_string(), r.wa.to_string()]);
        self.csv.write_record(&self.row)?;
        Ok(())
    }

    /// Flushes the trace and hands back what it was written into.
    pub fn finish(self) -> Result<W> {
        self.csv.into_inner().map_err(|e| anyhow::anyhow!("{}", e.error()))
    }
}

/// Writes `records` as CSV.
pub fn write(out: impl Write, n: usize, records: &[Record]) -> Result<()> {
    let mut w = Writer::new(out, n)?;
    for r in records {
        w.record(r)?;
    }
    w.finish().map(drop)
}

/// Writes `records` to the file `path`, whole or not at all ([`crate::files::write_atomic`]).
pub fn write_file(path: &std::path::Path, n: usize, records: &[Record]) -> Result<()> {
    crate::files::write_atomic(path, |w| write(w, n, records))
}

/// Reads a trace written by [`write`]; `n` is taken from the header.
pub fn read(input: impl Read) -> Result<(usize, Vec<Record>)> {
    let mut r = csv::Reader::from_reader(input);
    let head: Vec<String> = r.headers()?.iter().map(String::from).collect();
    let n = head.iter().filter(|h| h.starts_with("xhat")).count();
    if n < 2 || head != header(n) {
        bail!("not an etcnet trace: header is `{}`", head.join(","));
    }
    let mut records = Vec::new();
    for (line, row) in r.records().enumerate() {
        let row = row?;
        let num = |i: usize| -> Result<f64> {
            row[i].parse::<f64>().with_context(|| {
                format!("trace row {}: column `{}` is `{}`, not a number", line + 2, head[i], &row[i])
            })
        };
        let vec = |from: usize| -> Result<Vec<f64>> { (from..from + n).map(num).collect() };
        let after = 4 + 2 * n;
        records.push(Record {
            k: row[0].parse().with_context(|| format!("trace row {}: bad k `{}`", line + 2, &row[0]))?,
            y: num(1)?,
            yd: num(2)?,
            z1: num(3)?,
            x: vec(4)?,
            xhat: vec(4 + n)?,
            u: num(after)?,
            j: num(after + 1)?,
            event: num(after + 2)? != 0.0,
            theta: vec(after + 3)?,
            wc: num(after + 3 + n)?,
            wa: num(after + 4 + n)?,
        });
    }
    Ok((n, records))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_trace_reads_back_to_the_same_bits() {
        let r = Record {
            k: 4,
            y: 0.1 + 0.2,
            yd: -1e-310,
            z1: std::f64::consts::E,
            x: vec![1.0 / 3.0, -2.5e17],
            xhat: vec![0.0, -0.0],
            u: 123456.789e-12,
            j: f64::MIN_POSITIVE,
            event: true,
            theta: vec![7.0, 8.0],
            wc: 0.5,
            wa: 0.25,
        };
        let mut buf = Vec::new();
        write(&mut buf, 2, std::slice::from_ref(&r)).unwrap();
        let text = String::from_utf8(buf.clone()).unwrap();
        assert!(text.starts_with("k,y,yd,z1,x1,x2,xhat1,xhat2,u,J,event,"));
        let (n, back) = read(buf.as_slice()).unwrap();
        assert_eq!(n, 2);
        assert_eq!(back[0], r);
        assert_eq!(back[0].xhat[1].to_bits(), (-0.0f64).to_bits());
    }

    #[test]
    fn a_foreign_csv_is_refused() {
        let err = read("a,b\n1,2\n".as_bytes()).unwrap_err();
        assert!(err.to_string().contains("not an etcnet trace"));
    }
}
