"""The shared contract of panda bench, below every other module: topic names and QoS, messages and their
CDR bytes, events, the reference trajectory and its message, the bag format, configuration errors and
the Panda's joint data (see docs/design.md). It imports nothing of the project outside itself."""
