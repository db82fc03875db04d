#pragma once
// Umbrella header of the sasse C++ library.
#include "sasse/codec.hpp"
#include "sasse/decode.hpp"
#include "sasse/encoding.hpp"
#include "sasse/format.hpp"
#include "sasse/model.hpp"
#include "sasse/pgo.hpp"
#include "sasse/version.hpp"
#include "sasse/vlad.hpp"
