"""The wire contract every package imports: keys, messages, codec, schemas, zenoh settings, CLI plumbing.

It sits at the bottom of the import graph (it imports no other package of the project), so the
agent, the simulator, the supervisor and the recorder all speak one definition:

- :mod:`contract.wire`: key expressions, message types, schema version, encode/decode/validate,
  JSON Schemas;
- :mod:`contract.session`: zenoh session settings (loopback-safe, no multicast);
- :mod:`contract.cli`: the click plumbing shared by the console scripts.
"""
