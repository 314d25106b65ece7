"""The real-time engine, the DS1103's part: a paced run session (`realtime`), its frame timing
(`pacing`), scheduling class (`scheduling`), log writer (`logwriter`), late-frame evidence
(`stalls`) and deferred signals (`interrupts`), and the board (`board`) that runs it all in a
process of its own. Nothing here serves a network."""
