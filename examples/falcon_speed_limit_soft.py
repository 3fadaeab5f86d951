"""falcon_speed_limit.py with both speed limits soft: a violation of v m/s costs 1e4 v^2 per
second of the horizon (as much as a v m position error under the Falcon's Q = 1e4)."""

from falcon_speed_limit import make_limited

problem = make_limited("falcon_speed_limit_soft", soft=1e4)
