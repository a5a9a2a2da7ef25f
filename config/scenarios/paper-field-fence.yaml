# The sea trial with the electronic fence across the path (issue #5): the fence's east edge is
# 3 km from the start, so the boats must stop short of it and keep station inside, in the wind.
# Everything else is config/scenarios/paper-field.yaml.
#   usv-hil rig config/scenarios/paper-field-fence.yaml --out out/rig-paper-field-fence
name: paper-field-fence
description: The field formation runs into the fence 3 km out; each boat stops and keeps station
extends: paper-field.yaml
duration_s: 650                     # usv1 reaches the margin band at ~420 s; 3+ minutes of station
stop_at_path_end: false
fence:
  # The paper-field rectangle, local (-1300..1000 N, -1100..3000 E) about the path's start.
  inclusion_polygons:
    - points: [[35.6955205, 120.1381665], [35.7162499, 120.1381634],
               [35.7162459, 120.1834745], [35.6955165, 120.1834659]]
  path_outside: warn                # the path runs on through the east edge, on purpose
variants:
  recommended: {}
