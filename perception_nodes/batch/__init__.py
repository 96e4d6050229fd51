"""`perception batch`: many recorded drives through the perception pipeline in-process (no ROS graph), on
local worker processes or on Ray, resumable, one bad bag failing alone. No rclpy.

pipeline.py  the cores frame after frame as the nodes run them (also `perception bench graph`'s baseline)
task.py      one bag: results.mcap + summary.json, the input / configuration hashes, done or not
index.py     finding the bags, batch.json / batch.csv, the progress display
engines.py   local workers or Ray; run_batch()
drives.py    small synthetic drives as bags with ground truth (the bench, the tests)
"""
ENGINES = ("local", "ray")
