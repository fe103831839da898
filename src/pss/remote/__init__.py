"""Served policies: a frozen generator behind a websocket, in openpi's policy protocol.

- ``wire``: the msgpack codec (arrays tagged with dtype and shape; nothing is ever unpickled);
- ``client``: :class:`~pss.remote.client.PolicyClient`, numpy in and out, no torch, so a robot
  computer can use it alone;
- ``faults``: what can go wrong with a policy (a timeout, a dead server) and the drills that
  inject it;
- ``generator``: :class:`~pss.remote.generator.RemoteGenerator`, a served policy as a
  :class:`~pss.generators.base.Generator` (the caller supplies the noise), so ``pss train``,
  ``pss probe`` and the robot commands steer it exactly like a local base;
- ``server``: ``pss serve``, any Generator behind the wire.

This package sits directly above the generators, whose protocol it implements, and below
everything that steers (docs/design.md).
"""
