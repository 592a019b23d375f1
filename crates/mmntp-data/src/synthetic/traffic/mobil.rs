//! Lane-change decisions: MOBIL's incentive and safety criterion, the changes a driver must
//! make (a lane that ends, the exit ahead) and the discretionary ones it may.

use rand::Rng;

use super::{LaneChange, Simulation, DECISION_INTERVAL};
use crate::synthetic::SideLaneEnd;

/// A driver who must change lanes (a lane that ends, an exit ahead) looks again this often, s.
const MANDATORY_DECISION_INTERVAL: f64 = 0.2;

impl Simulation {
    /// MOBIL incentive (minus the threshold) for vehicle `c` to move to `target`, or `None`
    /// when the change is unsafe: a gap shorter than the jam distance on either side, or
    /// the changer or its new follower braking harder than the safe deceleration.
    fn lane_change_incentive(&self, c: usize, target: usize, t: f64) -> Option<f64> {
        let me = &self.vehicles[c];
        let d = me.direction;
        let b_safe = self.config.safe_deceleration;
        let new_leader = self.leader(d, target, me.s, c);
        let new_follower = self.follower(d, target, me.s, c);
        if let Some(l) = new_leader {
            if self.gap(c, l) < me.driver.jam_distance {
                return None;
            }
        }
        let mut others_gain = 0.0;
        if let Some(f) = new_follower {
            if self.gap(f, c) < self.vehicles[f].driver.jam_distance {
                return None;
            }
            let braking = self.idm_behind(f, Some(c));
            if braking < -b_safe {
                return None;
            }
            others_gain += braking - self.idm_behind(f, new_leader);
        }
        let after = self.idm_behind(c, new_leader);
        if after < -b_safe {
            return None;
        }
        let old_leader = self.leader(d, me.lane, me.s, c);
        let before = self.idm_in_lane(c, me.lane, old_leader, t);
        if let Some(f) = self.follower(d, me.lane, me.s, c) {
            others_gain += self.idm_behind(f, old_leader) - self.idm_behind(f, Some(c));
        }
        let bias = if target < me.lane {
            me.driver.keep_right_bias
        } else {
            -me.driver.keep_right_bias
        };
        Some(
            after - before + me.driver.politeness * others_gain + bias
                - me.driver.lane_change_threshold,
        )
    }

    /// A change the driver must make, if any: out of a side lane that ends (once the end is
    /// within the driver's look-ahead), or towards the off-ramp for a driver leaving there
    /// (into the auxiliary lane only once it exists alongside and there is room to finish).
    fn mandatory_target(&self, c: usize) -> Option<usize> {
        let side = self.side()?;
        let me = &self.vehicles[c];
        match side.end_kind {
            SideLaneEnd::Merge => {
                (me.lane == 0 && side.end - me.s < me.driver.merge_lookahead).then_some(1)
            }
            SideLaneEnd::Diverge if me.driver.exits => match me.lane {
                0 => None,
                1 => {
                    let finish = me.s + me.v * me.driver.lane_change_duration * 1.1 + 10.0;
                    (me.s - me.length >= side.start && finish < side.end).then_some(0)
                }
                lane => Some(lane - 1),
            },
            SideLaneEnd::Diverge => None,
        }
    }

    /// Whether a driver may choose to move from `from` to `target` at will: never into the
    /// side lane (it ends, or it is the exit's), and a driver heading for the exit does not
    /// move away from it.
    fn discretionary_allowed(&self, c: usize, from: usize, target: usize) -> bool {
        if self.side().is_none() {
            return true;
        }
        let me = &self.vehicles[c];
        target != 0 && !(me.driver.exits && target > from)
    }

    pub(super) fn decide_lane_changes(&mut self, t: f64) {
        for c in 0..self.vehicles.len() {
            let me = &self.vehicles[c];
            // The external vehicle changes lanes when its caller moves it.
            if me.change.is_some() || me.next_decision > t || me.driven.is_some() {
                continue;
            }
            let lane = me.lane;
            let mandatory = self.mandatory_target(c);
            let best = match mandatory {
                // Only MOBIL's safety criterion: the incentive is the road's.
                Some(target) => self.lane_change_incentive(c, target, t).map(|_| target),
                None => {
                    let highest = self.highest_lane(self.vehicles[c].class);
                    let mut best: Option<(f64, usize)> = None;
                    let candidates = [lane.checked_sub(1), (lane < highest).then_some(lane + 1)];
                    for target in candidates.into_iter().flatten() {
                        if !self.discretionary_allowed(c, lane, target) {
                            continue;
                        }
                        if let Some(incentive) = self.lane_change_incentive(c, target, t) {
                            if incentive > 0.0 && best.is_none_or(|(b, _)| incentive > b) {
                                best = Some((incentive, target));
                            }
                        }
                    }
                    best.map(|(_, target)| target)
                }
            };
            let me = &mut self.vehicles[c];
            me.next_decision = t + if mandatory.is_some() {
                MANDATORY_DECISION_INTERVAL
            } else {
                DECISION_INTERVAL
            };
            if let Some(target) = best {
                // A little variation between one driver's manoeuvres, kept inside the range.
                let (lo, hi) = self.config.lane_change_duration;
                let duration =
                    (me.driver.lane_change_duration * self.rng.gen_range(0.9..1.1)).clamp(lo, hi);
                me.change = Some(LaneChange {
                    from: lane,
                    to: target,
                    start: t,
                    duration,
                });
                let d = me.direction;
                self.stats.lane_changes_started[d] += 1;
                // From now on followers in the target lane see it as their leader.
                self.add_to_lane(d, target, c);
            }
        }
    }
}
