"""Privileged simulator state: what the low-dimensional reference policy sees instead of images.

Per step, the fruit's grasp point xyz and the height of its lowest point (m). No sensor
shows these; the env adds them to its observation only when asked (`privileged_state`),
the collector records them, and only the `state` policy variant reads them. That policy
separates what perception costs from what the actions and the closed loop cost
(docs/policy.md). A light module of its own, so importing the name pulls in nothing.
"""

FRUIT_STATE_KEY = "fruit_state"
FRUIT_STATE_DIM = 4
