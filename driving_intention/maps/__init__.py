"""Lane-map sources: readers that turn a map of some outside format into a `LaneMap`
(driving_intention/lanes.py). Autoware map folders and Autoware's LaneletMapBin archives are read by
`autoware` (driving_intention/maps/autoware.py); more will move here."""
