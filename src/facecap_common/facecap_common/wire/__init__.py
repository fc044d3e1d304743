"""The one owner of every facecap topic's message layout.

Each topic's message is packed and unpacked here and nowhere else: nodes, the recorder, the
synthetic rig and tests all call these functions. See the topic table in the README.
"""
