//! `steadytip-analysis`: offline signal analysis for the bench (no clock, no IPC).
