"""Running: a configuration resolved once, its episodes in closed loop over processes or Ray, claims and deadlines."""
