"""The world as it is: the quadrotor plant, the moving target, wind and drag, and the
true (dispersed) world a scenario's `uncertainty:` draws."""
