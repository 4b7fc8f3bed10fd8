"""The wire contract every package imports: keys, messages, codec, schemas, zenoh settings, CLI plumbing.

It sits at the bottom of the import graph (it imports no other package of the project), so the
agent, the simulator, the supervisor and the recorder all speak one definition:

- :mod:`contract.wire`: the public facade of the wire contract, re-exporting
  :mod:`contract.keys` (key expressions, wildcards included), :mod:`contract.messages` (msgspec
  Structs, schema version, bounds) and :mod:`contract.codec` (encode/decode/validate, JSON
  Schemas, ``WireError``);
- :mod:`contract.errors`: ``SmaError``, the root of the project's own errors;
- :mod:`contract.session`: zenoh session settings (loopback-safe, no multicast);
- :mod:`contract.credentials`: joining a secured fleet (identities, reading a security bundle,
  a process's client settings);
- :mod:`contract.ao_auth`: the simulated plant's output key (tagging and checking ``daq/ao``);
- :mod:`contract.net`: the default router endpoint and free loopback ports (no zenoh import);
- :mod:`contract.cli`: the click plumbing shared by the console scripts (``zenoh_options``).
"""
