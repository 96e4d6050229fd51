# Time from the source camera stamp to when one stage published its result.
string stage          # node / stage name, e.g. "detection"
float32 latency_ms    # [ms], measured on the receiving clock
float32 processing_ms # the stage's own compute time [ms]
