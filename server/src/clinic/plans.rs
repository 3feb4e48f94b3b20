//! A patient's plan: the prescribed dose of home practice (issue 13, item 1) — automatic TOOL
//! sessions of one task, `minutes_per_session` long, at weekly slots (their count is the
//! sessions per week), between two dates. The plan's sessions are made by the server
//! ([`occurrences`]) and run by the scheduler (`crate::jobs::scheduler`); replacing the plan
//! cancels its future sessions and makes the new ones, in one transaction
//! (`crate::db::plans::replace`).
//!
//! Owns: the plan's rules and its calendar arithmetic. Must not touch: HTTP, SQL text.

use time::{Date, Duration, OffsetDateTime, PrimitiveDateTime, Time, Weekday};

use super::ClinicError;

/// Longest plan: half a year.
pub const MAX_PLAN_DAYS: i64 = 183;
/// Most slots a week (four a day).
pub const MAX_SLOTS: usize = 28;

/// One weekly slot: ISO weekday (1 = Monday … 7 = Sunday) and time of day (UTC).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct Slot {
    pub weekday: u8,
    pub hour: u8,
    pub minute: u8,
}

impl Slot {
    /// Parse `weekday` (1–7) and `"HH:MM"`; errors name `slots[i].weekday` / `slots[i].time`.
    pub fn parse(i: usize, weekday: i64, time: &str) -> Result<Self, ClinicError> {
        let invalid = |field: &str, reason: String| ClinicError::Invalid {
            field: format!("slots[{i}].{field}"),
            reason,
        };
        if !(1..=7).contains(&weekday) {
            return Err(invalid(
                "weekday",
                format!("must be 1 (Monday) … 7 (Sunday), got {weekday}"),
            ));
        }
        let bad = || invalid("time", format!("expected HH:MM (UTC), got {time:?}"));
        let (h, m) = time.split_once(':').ok_or_else(bad)?;
        let (Ok(hour), Ok(minute)) = (h.parse::<u8>(), m.parse::<u8>()) else {
            return Err(bad());
        };
        if h.len() != 2 || m.len() != 2 || hour > 23 || minute > 59 {
            return Err(bad());
        }
        Ok(Self {
            weekday: u8::try_from(weekday).map_err(|_| bad())?,
            hour,
            minute,
        })
    }

    /// `"HH:MM"`.
    pub fn time_text(&self) -> String {
        format!("{:02}:{:02}", self.hour, self.minute)
    }
}

/// A plan as the clinic checks it.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    pub minutes_per_session: i64,
    pub slots: Vec<Slot>,
    pub valid_from: Date,
    pub valid_until: Date,
}

impl Plan {
    /// Check the dose: 1–[`MAX_SLOTS`] distinct slots, 5–120 minutes, `valid_until` on or
    /// after `valid_from` and at most [`MAX_PLAN_DAYS`] later, no slot overlapping the next.
    pub fn validate(&self) -> Result<(), ClinicError> {
        let invalid = |field: &str, reason: String| {
            Err(ClinicError::Invalid {
                field: field.to_owned(),
                reason,
            })
        };
        if self.slots.is_empty() || self.slots.len() > MAX_SLOTS {
            return invalid(
                "slots",
                format!("1 to {MAX_SLOTS} weekly slots, got {}", self.slots.len()),
            );
        }
        if !(5..=120).contains(&self.minutes_per_session) {
            return invalid(
                "minutes_per_session",
                format!("must be 5 … 120, got {}", self.minutes_per_session),
            );
        }
        if self.valid_until < self.valid_from {
            return invalid("valid_until", "must be on or after valid_from".to_owned());
        }
        if (self.valid_until - self.valid_from).whole_days() > MAX_PLAN_DAYS {
            return invalid(
                "valid_until",
                format!("a plan covers at most {MAX_PLAN_DAYS} days"),
            );
        }
        let mut week: Vec<i64> = self
            .slots
            .iter()
            .map(|s| {
                (i64::from(s.weekday) - 1) * 1440 + i64::from(s.hour) * 60 + i64::from(s.minute)
            })
            .collect();
        week.sort_unstable();
        for w in week.windows(2) {
            if w[1] - w[0] < self.minutes_per_session {
                return invalid(
                    "slots",
                    "two slots overlap (or repeat) at this session length".to_owned(),
                );
            }
        }
        if let (Some(first), Some(last)) = (week.first(), week.last())
            && first + 7 * 1440 - last < self.minutes_per_session
        {
            return invalid(
                "slots",
                "the week's last slot overlaps its first".to_owned(),
            );
        }
        Ok(())
    }

    pub fn sessions_per_week(&self) -> usize {
        self.slots.len()
    }
}

fn iso_weekday(w: Weekday) -> u8 {
    w.number_from_monday()
}

fn ms(t: OffsetDateTime) -> i64 {
    i64::try_from(t.unix_timestamp_nanos() / 1_000_000).unwrap_or(i64::MAX)
}

/// The plan's sessions that start after `after_ms`: `(start_ms, end_ms)` in time order, every
/// slot on every day from `valid_from` to `valid_until` (inclusive, UTC).
pub fn occurrences(plan: &Plan, after_ms: i64) -> Vec<(i64, i64)> {
    let mut out = Vec::new();
    let mut day = plan.valid_from;
    let mut slots = plan.slots.clone();
    slots.sort_unstable();
    while day <= plan.valid_until {
        for s in slots
            .iter()
            .filter(|s| s.weekday == iso_weekday(day.weekday()))
        {
            let Ok(t) = Time::from_hms(s.hour, s.minute, 0) else {
                continue;
            };
            let start = PrimitiveDateTime::new(day, t).assume_utc();
            let start_ms = ms(start);
            if start_ms > after_ms {
                out.push((
                    start_ms,
                    ms(start + Duration::minutes(plan.minutes_per_session)),
                ));
            }
        }
        let Some(next) = day.next_day() else {
            break;
        };
        day = next;
    }
    out
}

/// Start of the ISO week (Monday 00:00 UTC) that contains `at_ms`, and of the next.
pub fn week_of(at_ms: i64) -> (i64, i64) {
    let t = OffsetDateTime::from_unix_timestamp_nanos(i128::from(at_ms) * 1_000_000)
        .unwrap_or(OffsetDateTime::UNIX_EPOCH);
    let monday = t.date() - Duration::days(i64::from(iso_weekday(t.weekday())) - 1);
    let start = ms(PrimitiveDateTime::new(monday, Time::MIDNIGHT).assume_utc());
    (start, start + 7 * 86_400_000)
}

#[cfg(test)]
mod tests {
    use super::*;
    use time::macros::date;

    fn text(ms: i64) -> String {
        OffsetDateTime::from_unix_timestamp_nanos(i128::from(ms) * 1_000_000)
            .expect("in range")
            .format(&time::format_description::well_known::Rfc3339)
            .expect("formats")
    }

    fn plan(slots: &[(u8, u8, u8)], minutes: i64) -> Plan {
        Plan {
            minutes_per_session: minutes,
            slots: slots
                .iter()
                .map(|&(weekday, hour, minute)| Slot {
                    weekday,
                    hour,
                    minute,
                })
                .collect(),
            valid_from: date!(2026 - 12 - 21),
            valid_until: date!(2027 - 01 - 03),
        }
    }

    #[test]
    fn occurrences_follow_the_weekly_slots_between_the_dates() {
        // Mondays 09:00 and Thursdays 17:30, 20 min, over two weeks (Mon 21 Dec … Sun 3 Jan).
        let p = plan(&[(4, 17, 30), (1, 9, 0)], 20);
        p.validate().expect("valid");
        let occ = occurrences(&p, 0);
        let starts: Vec<String> = occ.iter().map(|(s, _)| text(*s)).collect();
        assert_eq!(
            starts,
            [
                "2026-12-21T09:00:00Z",
                "2026-12-24T17:30:00Z",
                "2026-12-28T09:00:00Z",
                "2026-12-31T17:30:00Z"
            ]
        );
        assert!(occ.iter().all(|(s, e)| e - s == 20 * 60_000));
        // Only those after a moment.
        let cut = occ[1].0;
        assert_eq!(occurrences(&p, cut).len(), 2);
        let (mon, next) = week_of(occ[1].0);
        assert_eq!(text(mon), "2026-12-21T00:00:00Z");
        assert_eq!(next - mon, 7 * 86_400_000);
    }

    #[test]
    fn a_dose_outside_the_rules_is_refused_naming_the_field() {
        let field = |p: Plan| match p.validate() {
            Err(ClinicError::Invalid { field, .. }) => field,
            other => format!("{other:?}"),
        };
        assert_eq!(field(plan(&[], 20)), "slots");
        assert_eq!(field(plan(&[(1, 9, 0)], 4)), "minutes_per_session");
        assert_eq!(field(plan(&[(1, 9, 0), (1, 9, 10)], 20)), "slots");
        assert_eq!(field(plan(&[(7, 23, 50), (1, 0, 0)], 20)), "slots");
        let mut p = plan(&[(1, 9, 0)], 20);
        p.valid_until = date!(2026 - 12 - 20);
        assert_eq!(field(p), "valid_until");
        let mut p = plan(&[(1, 9, 0)], 20);
        p.valid_until = date!(2027 - 12 - 20);
        assert_eq!(field(p), "valid_until");
        assert!(Slot::parse(0, 8, "09:00").is_err());
        assert!(Slot::parse(0, 1, "9:00").is_err());
        assert!(Slot::parse(0, 1, "24:00").is_err());
        assert_eq!(
            Slot::parse(2, 3, "07:05").expect("ok"),
            Slot {
                weekday: 3,
                hour: 7,
                minute: 5
            }
        );
    }
}
