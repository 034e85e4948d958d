"""Zenoh glue shared by every process: typed, validated, counted publish/subscribe.

Depends on zenoh, protocol/ and formation/ only. Processes talk to each other only through
the keys and messages of protocol/; this package carries them.
"""
