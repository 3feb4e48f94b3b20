//! The server link's disk spool and the agent's own prescription validation, without a
//! server: what survives a restart, what an ack deletes, what a reject quarantines.

use agent::server_link::spool::Spool;
use agent::server_link::validate_prescription;
use lar_core::protocol::link::{
    AxisImpedance, AxisName, PrescriptionDispatch, SampleType, TelemetryFrame,
};
use lar_core::safety::ImpedanceBounds;

fn frame(session_id: i64, first: u64) -> TelemetryFrame {
    TelemetryFrame {
        session_id,
        seq: 999, // overwritten by the spool
        first_sample: first,
        sample_rate_hz: 1000.0,
        sample_type: SampleType::F64,
        channels: vec!["t_s".into(), "x_m".into()],
        columns: vec![
            (0..100).map(|i| (first + i) as f64 * 1e-3).collect(),
            (0..100).map(|i| i as f64).collect(),
        ],
    }
}

#[test]
fn spooled_batches_survive_a_restart_in_order_and_acks_delete_them() {
    let dir = tempfile::tempdir().expect("dir");
    let spool = Spool::open(dir.path(), 1 << 20).expect("open");
    for k in 0..5 {
        let mut f = frame(7, k * 100);
        assert_eq!(spool.append(&mut f).expect("append"), (7, k));
        assert_eq!(f.seq, k);
    }
    let mut other = frame(3, 0);
    spool.append(&mut other).expect("append");
    // An interrupted write from a crash.
    std::fs::write(
        dir.path()
            .join("s00000000000000000007-q00000000000000000005.tdtf.tmp"),
        b"xx",
    )
    .expect("tmp");
    drop(spool);

    let spool = Spool::open(dir.path(), 1 << 20).expect("reopen");
    assert_eq!(
        spool.pending(),
        vec![(3, 0), (7, 0), (7, 1), (7, 2), (7, 3), (7, 4)]
    );
    assert!(
        !dir.path()
            .join("s00000000000000000007-q00000000000000000005.tdtf.tmp")
            .exists()
    );
    let bytes = spool.read((7, 2)).expect("read");
    let back = TelemetryFrame::decode(&bytes).expect("decodes");
    assert_eq!((back.seq, back.first_sample), (2, 200));

    for k in 0..5 {
        assert!(spool.ack((7, k)).expect("ack"));
    }
    assert!(
        !spool.ack((7, 0)).expect("repeated ack"),
        "a repeated ack is harmless"
    );
    assert!(spool.reject((3, 0)).expect("reject"));
    assert!(spool.is_empty());
    assert_eq!(spool.bytes(), 0);
    assert!(
        dir.path()
            .join("rejected/s00000000000000000003-q00000000000000000000.tdtf")
            .exists()
    );
    drop(spool);

    // Everything acked, agent restarted: sequence numbers continue, never reuse.
    let spool = Spool::open(dir.path(), 1 << 20).expect("reopen");
    assert!(spool.is_empty());
    assert_eq!(spool.next_seq(7), 5);
    assert_eq!(spool.next_seq(3), 1);
    assert_eq!(spool.next_seq(8), 0);
}

#[test]
fn a_full_spool_refuses_new_batches() {
    let dir = tempfile::tempdir().expect("dir");
    let one = frame(1, 0).encode().expect("encodes").len() as u64;
    let spool = Spool::open(dir.path(), 2 * one).expect("open");
    spool.append(&mut frame(1, 0)).expect("first");
    spool.append(&mut frame(1, 100)).expect("second");
    assert!(matches!(
        spool.append(&mut frame(1, 200)),
        Err(agent::server_link::spool::SpoolError::Full { .. })
    ));
    assert_eq!(spool.len(), 2);
    spool.ack((1, 0)).expect("ack");
    spool.append(&mut frame(1, 200)).expect("room again");
    assert_eq!(spool.pending(), vec![(1, 1), (1, 2)]);
}

fn dispatch(axes: Vec<(AxisName, f64, f64, f64)>) -> PrescriptionDispatch {
    PrescriptionDispatch {
        prescription_id: 1,
        version: 1,
        task: "peg_in_hole".into(),
        axes: axes
            .into_iter()
            .map(|(axis, m, b, k)| AxisImpedance {
                axis,
                mass_kg: m,
                damping_n_s_m: b,
                stiffness_n_m: k,
            })
            .collect(),
    }
}

#[test]
fn the_agent_validates_prescriptions_itself_naming_the_field() {
    let b = ImpedanceBounds::THESIS;
    // (3.29) and the NOTES 2-DOF reduction are accepted.
    assert!(matches!(
        validate_prescription(&dispatch(vec![(AxisName::Y, 3.89, 160.14, 3467.36)]), &b),
        Ok(p) if p.n_dof() == 1
    ));
    assert!(matches!(
        validate_prescription(
            &dispatch(vec![
                (AxisName::X, 10.3, 226.0, 3400.0),
                (AxisName::Y, 3.0, 49.0, 390.0)
            ]),
            &b
        ),
        Ok(p) if p.n_dof() == 2
    ));
    // ζ = 10 / (2 √(4·3000)) ≈ 0.046 < 0.6.
    let e = validate_prescription(&dispatch(vec![(AxisName::Y, 4.0, 10.0, 3000.0)]), &b)
        .expect_err("under-damped");
    assert_eq!(e.field, "impedance.damping_n_s_m");
    assert!(e.reason.contains("0.6"), "{}", e.reason);
    // Negative damping on the y axis: not passive.
    let e = validate_prescription(
        &dispatch(vec![
            (AxisName::X, 10.3, 226.0, 3400.0),
            (AxisName::Y, 3.0, -49.0, 390.0),
        ]),
        &b,
    )
    .expect_err("active");
    assert!(
        e.field.starts_with("impedance.damping_n_s_m"),
        "{}",
        e.field
    );
    let e = validate_prescription(&dispatch(vec![(AxisName::Y, f64::NAN, 1.0, 1.0)]), &b)
        .expect_err("nan");
    assert_eq!(e.field, "impedance.mass_kg");
    let e = validate_prescription(&dispatch(vec![]), &b).expect_err("no axes");
    assert_eq!(e.field, "axes");
}
