//! Which member of the family runs: the number of multiple-shooting intervals and open- or closed-loop
//! rollouts (Table I of the paper), and how the horizon is split into intervals.

use crate::error::SolverError;
use std::fmt;
use std::str::FromStr;

/// Number of multiple-shooting intervals M.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Intervals {
    /// One interval per stage, M = N (whatever N is): GNMS.
    EveryStage,
    /// A fixed number M of intervals, 1 <= M <= N.
    Count(usize),
}

/// A member of the Gauss-Newton shooting family: M intervals, rollouts open or closed loop.
///
/// | name | constructor | intervals | closed loop |
/// |---|---|---|---|
/// | single shooting | [`Variant::ss`] | 1 | no |
/// | iLQR | [`Variant::ilqr`] | 1 | yes |
/// | GNMS | [`Variant::gnms`] | N | (irrelevant) |
/// | GNMS(M) | [`Variant::gnms_m`] | M | no |
/// | iLQR-GNMS(M) | [`Variant::ilqr_gnms`] | M | yes |
///
/// With M = N every interval is one stage long, so no control is ever overwritten by a rollout and the
/// closed-loop flag has no effect: GNMS(N) and iLQR-GNMS(N) are GNMS.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Variant {
    pub intervals: Intervals,
    pub closed_loop: bool,
}

impl Variant {
    /// Single shooting: one interval, open-loop rollout.
    pub const fn ss() -> Self {
        Self {
            intervals: Intervals::Count(1),
            closed_loop: false,
        }
    }
    /// iLQR: one interval, closed-loop rollout with the Riccati feedback gains.
    pub const fn ilqr() -> Self {
        Self {
            intervals: Intervals::Count(1),
            closed_loop: true,
        }
    }
    /// GNMS: every stage is a multiple-shooting interval.
    pub const fn gnms() -> Self {
        Self {
            intervals: Intervals::EveryStage,
            closed_loop: false,
        }
    }
    /// GNMS(M): M intervals, open-loop rollouts.
    pub const fn gnms_m(m: usize) -> Self {
        Self {
            intervals: Intervals::Count(m),
            closed_loop: false,
        }
    }
    /// iLQR-GNMS(M): M intervals, closed-loop rollouts.
    pub const fn ilqr_gnms(m: usize) -> Self {
        Self {
            intervals: Intervals::Count(m),
            closed_loop: true,
        }
    }

    /// The number of intervals for a horizon of `n` stages; an error for M = 0 or M > N.
    pub fn interval_count(&self, n: usize) -> Result<usize, SolverError> {
        let m = match self.intervals {
            Intervals::EveryStage => n,
            Intervals::Count(m) => m,
        };
        if m == 0 || m > n {
            return Err(SolverError::InvalidIntervals {
                intervals: m,
                stages: n,
            });
        }
        Ok(m)
    }
}

impl fmt::Display for Variant {
    /// The same spelling that [`FromStr`] accepts: `ss`, `ilqr`, `gnms`, `gnms:M`, `ilqr-gnms:M`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (self.intervals, self.closed_loop) {
            (Intervals::EveryStage, false) => write!(f, "gnms"),
            (Intervals::EveryStage, true) => write!(f, "ilqr-gnms:N"),
            (Intervals::Count(1), false) => write!(f, "ss"),
            (Intervals::Count(1), true) => write!(f, "ilqr"),
            (Intervals::Count(m), false) => write!(f, "gnms:{m}"),
            (Intervals::Count(m), true) => write!(f, "ilqr-gnms:{m}"),
        }
    }
}

/// A variant name that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown algorithm `{0}`: expected ss, ilqr, gnms, gnms:M or ilqr-gnms:M with M a positive integer")]
pub struct ParseVariantError(pub String);

impl FromStr for Variant {
    type Err = ParseVariantError;

    /// Parses `ss | ilqr | gnms | gnms:M | ilqr-gnms:M` (M a positive integer, or `N` for every stage).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = || ParseVariantError(s.to_string());
        let count = |m: &str| -> Result<Intervals, ParseVariantError> {
            if m == "N" {
                return Ok(Intervals::EveryStage);
            }
            match m.parse::<usize>() {
                Ok(m) if m > 0 => Ok(Intervals::Count(m)),
                _ => Err(bad()),
            }
        };
        match s.trim() {
            "ss" => Ok(Self::ss()),
            "ilqr" => Ok(Self::ilqr()),
            "gnms" => Ok(Self::gnms()),
            t => {
                if let Some(m) = t.strip_prefix("gnms:") {
                    Ok(Self {
                        intervals: count(m)?,
                        closed_loop: false,
                    })
                } else if let Some(m) = t.strip_prefix("ilqr-gnms:") {
                    Ok(Self {
                        intervals: count(m)?,
                        closed_loop: true,
                    })
                } else {
                    Err(bad())
                }
            }
        }
    }
}

/// The split of N stages into M multiple-shooting intervals.
///
/// With l = floor(N / M) and r = N mod M, the first M - r intervals have length l and the last r have
/// length l + 1. So every interval length differs from N / M by less than one, exactly M intervals exist,
/// and when M divides N the starts are the paper's grid {0, l, 2l, ...}; when it does not, the grid is
/// regular up to stage (M - r) l and the last r intervals (the last one included) are one stage longer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Partition {
    stages: usize,
    intervals: usize,
    short_len: usize,
    long_count: usize,
}

impl Partition {
    /// Splits `stages` into `intervals` (1 <= intervals <= stages).
    pub fn new(stages: usize, intervals: usize) -> Result<Self, SolverError> {
        if intervals == 0 || intervals > stages {
            return Err(SolverError::InvalidIntervals { intervals, stages });
        }
        Ok(Self {
            stages,
            intervals,
            short_len: stages / intervals,
            long_count: stages % intervals,
        })
    }

    pub fn stages(&self) -> usize {
        self.stages
    }

    pub fn intervals(&self) -> usize {
        self.intervals
    }

    /// Number of leading intervals of length [`Self::short_len`].
    pub fn short_count(&self) -> usize {
        self.intervals - self.long_count
    }

    /// floor(N / M): length of the leading intervals; the trailing ones are one longer.
    pub fn short_len(&self) -> usize {
        self.short_len
    }

    /// The first stage of interval `i`.
    pub fn start(&self, i: usize) -> usize {
        let s = self.short_count();
        if i <= s {
            i * self.short_len
        } else {
            s * self.short_len + (i - s) * (self.short_len + 1)
        }
    }

    /// Whether stage `n` starts an interval (its state is a free decision variable).
    pub fn is_start(&self, n: usize) -> bool {
        let split = self.short_count() * self.short_len;
        if n < split {
            n.is_multiple_of(self.short_len)
        } else {
            (n - split).is_multiple_of(self.short_len + 1)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for s in [
            "ss",
            "ilqr",
            "gnms",
            "gnms:5",
            "ilqr-gnms:25",
            "ilqr-gnms:N",
        ] {
            assert_eq!(s.parse::<Variant>().unwrap().to_string(), s);
        }
        assert_eq!("gnms:N".parse::<Variant>().unwrap(), Variant::gnms());
        assert_eq!("gnms:1".parse::<Variant>().unwrap(), Variant::ss());
        assert_eq!("ilqr-gnms:1".parse::<Variant>().unwrap(), Variant::ilqr());
        for bad in ["", "gnms:0", "gnms:-3", "ilqr:4", "GNMS", "gnms:x"] {
            assert!(bad.parse::<Variant>().is_err(), "{bad}");
        }
    }

    #[test]
    fn zero_or_too_many_intervals_are_errors() {
        assert!(Variant::gnms_m(0).interval_count(10).is_err());
        assert!(Variant::gnms_m(11).interval_count(10).is_err());
        assert_eq!(Variant::gnms().interval_count(10).unwrap(), 10);
        assert!(Partition::new(10, 0).is_err());
    }

    #[test]
    fn partition_covers_the_horizon_with_lengths_differing_by_at_most_one() {
        for n in 1..40 {
            for m in 1..=n {
                let p = Partition::new(n, m).unwrap();
                assert_eq!(p.start(0), 0);
                assert_eq!(p.start(m), n, "n={n} m={m}");
                let starts: Vec<usize> = (0..n).filter(|&k| p.is_start(k)).collect();
                assert_eq!(starts, (0..m).map(|i| p.start(i)).collect::<Vec<_>>());
                for i in 0..m {
                    let len = p.start(i + 1) - p.start(i);
                    assert!(len == n / m || len == n / m + 1);
                }
                // The longer intervals are the last ones.
                assert_eq!(p.start(m) - p.start(m - 1), n.div_ceil(m));
            }
        }
        let p = Partition::new(300, 5).unwrap();
        assert_eq!(
            (0..5).map(|i| p.start(i)).collect::<Vec<_>>(),
            [0, 60, 120, 180, 240]
        );
    }
}
