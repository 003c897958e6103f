"""The capture protocol of the paper (section 4; DESIGN.md 10), run live by the daemon.

Modules, one job each:
  poses:       per-finger bent/extended classification (subject range, hysteresis), extremal pose codes
  transitions: extremal-pose transitions a -> b with their frame ranges
  viewpoint:   the palm's orientation relative to the camera -> the 16 third-person / egocentric regions
  coverage:    per-subject coverage (496 pairs, 16 regions, per-dof angle histograms), JSON persistence
  live:        ProtocolTracker: annotations in, coverage and markers out (what the service runs per frame)
  prompts:     the next pair / region by largest deficit, as a sentence an operator reads out
  service:     ProtocolService: the hooks the capture service calls (record start/stop, frames, status)
  panel:       the coverage panel of `status --watch`
  rebuild:     coverage recomputed from recordings (/hand/annotation)
  report:      summary, PNG plots and a JSON manifest (`bighand-capture coverage`)
  script:      simulated subjects and scripted sessions with a known truth (tests, bench)
docs/PROTOCOL.md describes the axes, bin edges and thresholds.
"""
