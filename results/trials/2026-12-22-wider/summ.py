"""summ.py LABEL=EVALDIR ...: one row per run of a 1000-track validation eval (metrics.csv)."""
import csv, sys
print("run,tracks,successes,success_rate,mean_waypoints,crashes,payload_ground,timeouts,mean_completion_s")
for a in sys.argv[1:]:
    lab, d = a.split("=")
    r = list(csv.DictReader(open(f"{d}/metrics.csv")))
    ok = [x for x in r if x["success"] == "True"]
    cr = [x for x in r if x["crash_cause"]]
    print(f"{lab},{len(r)},{len(ok)},{len(ok)/len(r):.3f},{sum(int(x['waypoints_passed']) for x in r)/len(r):.2f},{len(cr)},"
          f"{sum('payload_ground' in x['crash_cause'] for x in cr)},{sum(x['timed_out']=='True' for x in r)},"
          f"{sum(float(x['completion_time_s']) for x in ok)/max(len(ok),1):.2f}")
