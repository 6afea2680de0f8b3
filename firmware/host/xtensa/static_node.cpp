// One NodeCore in static storage, as the sketch holds it: its size is the core's static RAM.
#include "node_core.h"

flextrack::NodeCore g_node_for_size;
