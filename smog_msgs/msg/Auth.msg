# Proof of who sent a protocol message (smog_common/auth.py, docs/security.md). Every message
# of the slot protocol carries one; a receiver verifies it before anything else.

# The signing identity, as the mission's keystore names it: the node's fully qualified name,
# e.g. "/assimilator", "/drone_0/drone", "/drone_0/policy".
string signer

# The mission the message belongs to (the keystore's mission id): a message of another
# mission, replayed into this one, is refused.
string mission

# Per-signer sequence number: increasing over the signer's life, restarts included (it
# starts from the signer's wall clock in ns); a re-send repeats the message as it was.
uint64 seq

# Ed25519 signature (64 bytes) over the canonical encoding of the topic, the message type
# and every field of the message but this one. Empty inside a message that is not sent on
# its own (the maps of a GlobalState: the state's signature covers them).
uint8[] signature
