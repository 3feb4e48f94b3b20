//! The session CSV of `lar identify` (`t,y,fy` 1-DOF or `t,x,y,fx,fy` 2-DOF; SI units; the
//! force is the one applied by the therapist on the handle; uniform sampling), its parsing and
//! validation, and the identification report ([`IdentifyReport`], thesis 3.3, 4.3) the CLI
//! prints and the server's `POST /api/v1/analysis/identify` answers. The identification itself
//! is [`crate::identify`].

use super::CaseError;
use crate::LarError;
use crate::identify::{AxisIdentification, IdentifyConfig, Method, identify_axis};
use serde::Serialize;
use std::collections::BTreeMap;

/// One axis's columns.
#[derive(Debug, Clone)]
pub struct AxisColumns {
    pub name: String,
    pub position_m: Vec<f64>,
    pub force_n: Vec<f64>,
}

/// A parsed, validated session.
#[derive(Debug, Clone)]
pub struct Session {
    pub sample_rate_hz: f64,
    pub axes: Vec<AxisColumns>,
}

fn invalid(field: impl Into<String>, reason: impl Into<String>) -> CaseError {
    CaseError::Lar(LarError::invalid(field, reason))
}

fn malformed(field: Option<String>, message: impl Into<String>) -> CaseError {
    CaseError::Malformed {
        format: "CSV",
        message: message.into(),
        field,
    }
}

/// Slowest sampling a session CSV may have: the default low-pass (5 Hz) needs its Nyquist
/// well above it, and a `t` column in milliseconds reads as 1 Hz.
pub const MIN_SAMPLE_RATE_HZ: f64 = 20.0;

/// Parse a session CSV (`t,y,fy` or `t,x,y,fx,fy`, columns in any order). Rejects missing or
/// unknown columns, non-numeric or non-finite values, non-increasing or non-uniform `t`
/// (relative deviation of a step from the mean step above 1 %) or a sample rate below
/// [`MIN_SAMPLE_RATE_HZ`], naming the row (1-based data row; the header is line 1, so data row
/// r is line r + 1) and the column.
pub fn parse_session_csv(text: &str) -> Result<Session, CaseError> {
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let headers: Vec<String> = reader
        .headers()
        .map_err(|e| malformed(Some("header".to_owned()), e.to_string()))?
        .iter()
        .map(str::to_owned)
        .collect();
    let find = |name: &str| headers.iter().position(|h| h == name);
    let axis_names: &[&str] = if find("x").is_some() || find("fx").is_some() {
        &["x", "y"]
    } else {
        &["y"]
    };
    let mut required = vec!["t".to_owned()];
    required.extend(axis_names.iter().map(|a| (*a).to_owned()));
    required.extend(axis_names.iter().map(|a| format!("f{a}")));
    for r in &required {
        if find(r).is_none() {
            return Err(invalid(
                r.as_str(),
                format!(
                    "missing column (header must be `t,y,fy` or `t,x,y,fx,fy`, got `{}`)",
                    headers.join(",")
                ),
            ));
        }
    }
    if let Some((k, extra)) = headers
        .iter()
        .enumerate()
        .find(|(_, h)| !required.contains(h))
    {
        // A blank name (`t,y,fy,`) has no name to report: name its position instead.
        let field = if extra.is_empty() {
            format!("header, column {}", k + 1)
        } else {
            extra.clone()
        };
        return Err(invalid(
            field,
            "unknown column (header must be `t,y,fy` or `t,x,y,fx,fy`)",
        ));
    }
    let idx: Vec<usize> = required.iter().filter_map(|r| find(r)).collect();
    let mut cols: Vec<Vec<f64>> = vec![Vec::new(); required.len()];
    let mut record = csv::StringRecord::new();
    let mut row = 0;
    loop {
        row += 1;
        match reader.read_record(&mut record) {
            Ok(true) => {}
            Ok(false) => break,
            Err(e) => return Err(malformed(Some(format!("row {row}")), e.to_string())),
        }
        if record.len() != headers.len() {
            return Err(malformed(
                Some(format!("row {row}")),
                format!(
                    "has {} fields, the header has {}",
                    record.len(),
                    headers.len()
                ),
            ));
        }
        for (c, &i) in idx.iter().enumerate() {
            let raw = &record[i];
            let value: f64 = raw.parse().map_err(|_| {
                invalid(
                    format!("row {row}, column {}", required[c]),
                    format!("not a number: `{raw}`"),
                )
            })?;
            if !value.is_finite() {
                return Err(invalid(
                    format!("row {row}, column {}", required[c]),
                    format!("must be finite, got `{raw}`"),
                ));
            }
            cols[c].push(value);
        }
    }
    let t = &cols[0];
    if t.len() < 2 {
        return Err(invalid(
            "t",
            format!("needs at least 2 rows, got {}", t.len()),
        ));
    }
    for i in 1..t.len() {
        if t[i] <= t[i - 1] {
            return Err(invalid(
                format!("row {}, column t", i + 1),
                format!("not increasing: {} after {}", t[i], t[i - 1]),
            ));
        }
    }
    let dt = (t[t.len() - 1] - t[0]) / (t.len() - 1) as f64;
    // Finite times can still span more than f64 (`-1e308 … 1e308`: an infinite step, which the
    // uniformity test below cannot judge) or step so finely that the rate overflows.
    if !(dt.is_finite() && dt > 0.0 && (1.0 / dt).is_finite()) {
        return Err(invalid(
            "t",
            format!(
                "time step {dt} s out of range (sample rate {} Hz)",
                1.0 / dt
            ),
        ));
    }
    if 1.0 / dt < MIN_SAMPLE_RATE_HZ {
        return Err(invalid(
            "t",
            format!(
                "sample rate {} Hz (mean step {dt} s) is below {MIN_SAMPLE_RATE_HZ} Hz, too slow \
                 to identify an arm (the thesis's sessions are 1000 Hz): is `t` in seconds, \
                 not milliseconds?",
                1.0 / dt
            ),
        ));
    }
    for i in 1..t.len() {
        let step = t[i] - t[i - 1];
        if (step - dt).abs() > 0.01 * dt {
            return Err(invalid(
                format!("row {}, column t", i + 1),
                format!("non-uniform sampling: step {step} s, mean step {dt} s (tolerance 1 %)"),
            ));
        }
    }
    let n_axes = axis_names.len();
    let axes = axis_names
        .iter()
        .enumerate()
        .map(|(k, name)| AxisColumns {
            name: (*name).to_owned(),
            position_m: std::mem::take(&mut cols[1 + k]),
            force_n: std::mem::take(&mut cols[1 + n_axes + k]),
        })
        .collect();
    Ok(Session {
        sample_rate_hz: 1.0 / dt,
        axes,
    })
}

/// Identify every axis of `session` with `method`.
pub fn identify_session(
    session: &Session,
    method: Method,
    cfg: &IdentifyConfig,
) -> Result<BTreeMap<String, AxisIdentification>, CaseError> {
    let mut out = BTreeMap::new();
    for a in &session.axes {
        let r = identify_axis(
            &a.name,
            &a.position_m,
            &a.force_n,
            session.sample_rate_hz,
            method,
            cfg,
        )?;
        out.insert(a.name.clone(), r);
    }
    Ok(out)
}

/// The report of `lar identify`: `{"axes": {name: AxisIdentification}, "method": "thesis" |
/// "pooled", "elapsed_s"}`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IdentifyReport {
    /// Per axis, by name (`x`, `y`).
    pub axes: BTreeMap<String, AxisIdentification>,
    /// [`Method::name`].
    pub method: &'static str,
    /// The identification alone, after the CSV is parsed (so it compares with the scipy peer's
    /// `identify_seconds`), s.
    pub elapsed_s: f64,
}

/// Parse a session CSV and identify every axis with `method` (the default configuration).
pub fn identify_report(text: &str, method: Method) -> Result<IdentifyReport, CaseError> {
    let session = parse_session_csv(text)?;
    let start = std::time::Instant::now();
    let axes = identify_session(&session, method, &IdentifyConfig::default())?;
    let elapsed_s = start.elapsed().as_secs_f64();
    Ok(IdentifyReport {
        axes,
        method: method.name(),
        elapsed_s,
    })
}

/// Parse a `--method` / `?method=` value.
pub fn parse_method(field: &str, text: &str) -> Result<Method, CaseError> {
    match text {
        "thesis" => Ok(Method::Thesis),
        "pooled" => Ok(Method::Pooled),
        other => Err(invalid(
            field,
            format!("must be \"thesis\" or \"pooled\", got {other:?}"),
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field_of(e: CaseError) -> String {
        match e {
            CaseError::Lar(l) => l.field().unwrap_or_default().to_owned(),
            other => panic!("unexpected {other}"),
        }
    }

    /// The committed example (`lar simulate --seconds 60 --seed 1`: Table 3.1 average arm, no
    /// voluntary correction) through parsing and both methods, as `lar identify` runs them.
    #[test]
    fn committed_example_is_identified() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../examples/session_1dof.csv");
        let text = std::fs::read_to_string(path).expect("example");
        let session = parse_session_csv(&text).expect("ok");
        assert!((session.sample_rate_hz - 1000.0).abs() < 1e-6);
        let cfg = IdentifyConfig::default();
        for (method, tol) in [(Method::Pooled, 0.05), (Method::Thesis, 0.15)] {
            let axes = identify_session(&session, method, &cfg).expect("identifies");
            let y = &axes["y"];
            for (e, t) in [(y.m, 1.92), (y.b, 55.54), (y.k, 1454.52)] {
                assert!((e / t - 1.0).abs() < tol, "{method:?}: {e} vs {t}");
            }
            let v = serde_json::to_value(y).expect("serialises");
            let mut keys: Vec<&str> = v
                .as_object()
                .expect("object")
                .keys()
                .map(|k| k.as_str())
                .collect();
            keys.sort_unstable();
            assert_eq!(
                keys,
                [
                    "b",
                    "ci95",
                    "k",
                    "m",
                    "n_positive",
                    "n_total",
                    "onsets_s",
                    "reliable",
                    "vaf",
                    "window_ms"
                ]
            );
        }
    }

    #[test]
    fn parses_one_and_two_dof() {
        let s = parse_session_csv("t,y,fy\n0,0,1\n0.001,0.1,2\n0.002,0.2,3\n").expect("ok");
        assert!((s.sample_rate_hz - 1000.0).abs() < 1e-6);
        assert_eq!(s.axes[0].force_n, vec![1.0, 2.0, 3.0]);
        let s = parse_session_csv("t,x,y,fx,fy\n0,1,2,3,4\n0.001,5,6,7,8\n").expect("ok");
        assert_eq!(s.axes[0].name, "x");
        assert_eq!(s.axes[1].position_m, vec![2.0, 6.0]);
        assert_eq!(s.axes[1].force_n, vec![4.0, 8.0]);
    }

    #[test]
    fn ragged_rows_are_malformed() {
        let e = parse_session_csv("t,y,fy\n0,0,1\n0.001,0\n").expect_err("ragged");
        assert!(matches!(e, CaseError::Malformed { .. }), "{e}");
        assert_eq!(e.field(), Some("row 2"));
    }

    #[test]
    fn rejections_name_the_field_and_row() {
        let bad = [
            ("t,y\n0,1\n0.001,2\n", "fy"),
            ("t,y,fy,z\n0,1,2,3\n", "z"),
            (",t,\"y\",fy\n", "header, column 1"),
            ("t,y,fy,\n0,1,2,\n", "header, column 4"),
            ("t,y,fy\n0,0,1\n0.001,NaN,2\n", "row 2, column y"),
            ("t,y,fy\n0,0,1\n0.001,abc,2\n", "row 2, column y"),
            ("t,y,fy\n0,0,1\n0.001,0,2\n0.001,0,2\n", "row 3, column t"),
            (
                "t,y,fy\n0,0,1\n0.001,0,2\n0.0025,0,2\n0.003,0,1\n",
                "row 3, column t",
            ),
            ("t,y,fy\n0,0,1\n", "t"),
            ("t,y,fy\n-1e308,0,1\n1e308,0,1\n", "t"),
            ("t,y,fy\n0,0,1\n5e-324,0,1\n", "t"),
        ];
        for (csv, field) in bad {
            let e = parse_session_csv(csv).expect_err(csv);
            assert_eq!(field_of(e), field, "{csv}");
        }
        // `t` in milliseconds: said so, not left to the filter's cutoff check.
        let e = parse_session_csv("t,y,fy\n0,0,1\n1,0,2\n2,0,3\n").expect_err("1 Hz");
        let text = e.to_string();
        assert!(
            text.contains("`t`") && text.contains("milliseconds"),
            "{text}"
        );
    }
}
