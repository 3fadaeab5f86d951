"""unicycle_obstacle.py with the keep-out constraint soft: a violation of v m^2 costs
1e4 v^2 per second of the horizon (as much as a 2.2 v m position error under Q = 20)."""

from unicycle_obstacle import make_obstacle

problem = make_obstacle("unicycle_obstacle_soft", soft=1e4)
