//! Names of the recorded telemetry channels (the `recordings.channels` list of the server, the
//! columns of a telemetry block) and how they map onto the session CSV of `lar identify`.
//!
//! A channel name is `<signal>_<unit>`. The master agent of a TIL session records, per task
//! axis `a` (`y` for screwdriving, `x` and `y` for peg-in-hole):
//! - `a_m`: the handle's Cartesian position along `a`, relative to the therapist's task zero, m;
//! - `fa_n`: the force applied **by the therapist on the handle** along `a`, N
//!
//! (the sign convention of [`crate::sim`] and [`crate::identify`]). [`TIME`] (`t_s`, the loop
//! clock) may be recorded as well; any further channels (`slave_y_m`, `q1_rad`, …) are allowed
//! and ignored by the identification. Recommended order: `t_s`, positions, forces, others.

/// The loop clock, s (optional).
pub const TIME: &str = "t_s";

/// The position channel of `axis` (e.g. `y_m`).
pub fn position(axis: &str) -> String {
    format!("{axis}_m")
}

/// The hand-force channel of `axis` (e.g. `fy_n`).
pub fn force(axis: &str) -> String {
    format!("f{axis}_n")
}

/// The home agent's reference-shaping flag: 1 in a sample whose TOOL reference was shaped into
/// the joint envelope, else 0.
pub const SHAPING: &str = "shaping";

/// The TOOL reference (the shaped target the slave tracks) along `axis`, m (`target_y_m`).
pub fn target(axis: &str) -> String {
    format!("target_{axis}_m")
}

/// The patient (slave) side's position along `axis` in a master's TIL upload (`slave_y_m`).
pub fn slave_position(axis: &str) -> String {
    format!("slave_{}", position(axis))
}

/// The patient (slave) side's force along `axis` in a master's TIL upload (`slave_fy_n`).
pub fn slave_force(axis: &str) -> String {
    format!("slave_{}", force(axis))
}

/// What a home agent uploads for `axes`: `t_s, <a>_m…, f<a>_n…, target_<a>_m…, shaping`.
pub fn home_upload(axes: &[&str]) -> Vec<String> {
    let mut out = master_til(axes);
    out.extend(axes.iter().map(|a| target(a)));
    out.push(SHAPING.to_owned());
    out
}

/// What a master agent uploads for `axes`: the TIL recording plus the patient side,
/// `t_s, <a>_m…, f<a>_n…, slave_<a>_m…, slave_f<a>_n…`.
pub fn master_upload(axes: &[&str]) -> Vec<String> {
    let mut out = master_til(axes);
    out.extend(axes.iter().map(|a| slave_position(a)));
    out.extend(axes.iter().map(|a| slave_force(a)));
    out
}

/// The canonical channel list of a master-side TIL recording for `axes`:
/// `t_s, <a>_m…, f<a>_n…`.
pub fn master_til(axes: &[&str]) -> Vec<String> {
    let mut out = vec![TIME.to_owned()];
    out.extend(axes.iter().map(|a| position(a)));
    out.extend(axes.iter().map(|a| force(a)));
    out
}

/// Column indices of the position and force channels of each of `axes` in `channels`, or the
/// name of the first missing one.
pub fn axis_columns(channels: &[String], axes: &[&str]) -> Result<Vec<(usize, usize)>, String> {
    let find = |name: String| channels.iter().position(|c| *c == name).ok_or(name);
    axes.iter()
        .map(|a| Ok((find(position(a))?, find(force(a))?)))
        .collect()
}

/// The session-CSV header for `axes` (`t,y,fy` or `t,x,y,fx,fy`).
pub fn csv_header(axes: &[&str]) -> String {
    let mut out = String::from("t");
    for a in axes {
        out.push(',');
        out.push_str(a);
    }
    for a in axes {
        out.push_str(",f");
        out.push_str(a);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_map_onto_the_csv() {
        let ch = master_til(&["x", "y"]);
        assert_eq!(ch, ["t_s", "x_m", "y_m", "fx_n", "fy_n"]);
        assert_eq!(axis_columns(&ch, &["x", "y"]), Ok(vec![(1, 3), (2, 4)]));
        assert_eq!(axis_columns(&ch[..3], &["y"]), Err("fy_n".to_owned()));
        assert_eq!(csv_header(&["x", "y"]), "t,x,y,fx,fy");
        assert_eq!(csv_header(&["y"]), "t,y,fy");
    }
}
