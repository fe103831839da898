"""The robot learning system (paper Sec. IV): the Robot / Operator / Clock protocols, the
training state machine (synchronous queries, reset-time learning), latency-aware asynchronous
deployment, the policy server and its client, and a simulated robot that implements the same
protocols (docs/robot.md)."""
