# Features of a height map (celebi.features): Λe = depth, start, length; Λl = hole area/start, peak
# start/end. NaN where a location does not exist; flag_names/flags say which regions were found.
string kind
string[] names
float64[] values
string[] flag_names
bool[] flags
