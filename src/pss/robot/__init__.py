"""The robot learning system (paper Sec. IV): the Robot / Operator / Clock protocols, the
training state machine (synchronous queries, reset-time learning), latency-aware asynchronous
deployment, and a simulated robot that implements the same protocols (docs/robot.md). The
policy server and its client are in :mod:`pss.remote`."""
