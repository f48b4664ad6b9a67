"""Other libraries' learners on uavbs_v0, writing run directories that `uavbs_marl.report` reads next to ours.

Each integration is an optional extra with its own dependencies (see docs/interop.md); importing this
package needs none of them.
"""
