#pragma once
// One serialise function for save and load. A type describes its fields once, in a
// `template <typename Archive> void Serialize(Archive& ar, T& value)` found by lookup;
// `SaveArchive` writes them to a BinaryWriter, `LoadArchive` reads them back from a
// BinaryReader, so the field list cannot drift between the writer and the reader.
//
// Loading is defensive: every count is bounded by the bytes left in the file (a corrupt
// count cannot trigger a huge allocation), every floating-point value must be finite, and
// errors are IoError naming the file and the field.

#include <cmath>
#include <cstdint>
#include <deque>
#include <map>
#include <optional>
#include <set>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "core/util/binary_io.h"

namespace piazza {

class SaveArchive {
 public:
  static constexpr bool kLoading = false;
  explicit SaveArchive(BinaryWriter* writer) : writer_(writer) {}

  // A trivially copyable value (integers, enums, floating point, plain structs of those).
  template <typename T>
  void Value(T& value, const char* /*what*/) {
    static_assert(std::is_trivially_copyable_v<T>);
    writer_->Write(value);
  }
  void String(std::string& value, const char* /*what*/) { writer_->WriteString(value); }
  // The number of items that follow; `min_item_bytes` bounds it when loading.
  void Count(uint64_t& count, const char* /*what*/, size_t /*min_item_bytes*/) {
    writer_->Write(count);
  }

 private:
  BinaryWriter* writer_;
};

class LoadArchive {
 public:
  static constexpr bool kLoading = true;
  explicit LoadArchive(BinaryReader* reader) : reader_(reader) {}

  template <typename T>
  void Value(T& value, const char* what) {
    static_assert(std::is_trivially_copyable_v<T>);
    value = reader_->Read<T>(what);
    if constexpr (std::is_floating_point_v<T>) {
      if (!std::isfinite(value)) Fail(std::string("non-finite ") + what);
    }
  }
  void String(std::string& value, const char* what) { value = reader_->ReadString(what); }
  void Count(uint64_t& count, const char* what, size_t min_item_bytes) {
    count = reader_->ReadCount(what, min_item_bytes);
  }
  // Throws IoError naming the file.
  [[noreturn]] void Fail(const std::string& message) const {
    throw IoError(reader_->path(), message);
  }
  const std::filesystem::path& path() const { return reader_->path(); }

 private:
  BinaryReader* reader_;
};

// --- containers ------------------------------------------------------------------------
// Each element goes through `item(ar, element)`; `min_item_bytes` is the smallest size of
// one element on disk.

template <typename Archive, typename T, typename Item>
void SerializeVector(Archive& ar, std::vector<T>& values, const char* what, size_t min_item_bytes,
                     Item item) {
  uint64_t count = values.size();
  ar.Count(count, what, min_item_bytes);
  if constexpr (Archive::kLoading) values.assign(count, T{});
  for (T& value : values) item(ar, value);
}

template <typename Archive, typename K, typename V, typename Item>
void SerializeMap(Archive& ar, std::map<K, V>& values, const char* what, size_t min_item_bytes,
                  Item item) {
  uint64_t count = values.size();
  ar.Count(count, what, min_item_bytes);
  if constexpr (Archive::kLoading) {
    values.clear();
    for (uint64_t i = 0; i < count; ++i) {
      std::pair<K, V> entry{};
      item(ar, entry.first, entry.second);
      if (!values.emplace(std::move(entry)).second)
        ar.Fail(std::string("duplicate key in ") + what);
    }
  } else {
    for (auto& [key, value] : values) {
      K copy = key;
      item(ar, copy, value);
    }
  }
}

template <typename Archive, typename K>
void SerializeSet(Archive& ar, std::set<K>& values, const char* what) {
  static_assert(std::is_trivially_copyable_v<K>);
  uint64_t count = values.size();
  ar.Count(count, what, sizeof(K));
  if constexpr (Archive::kLoading) {
    values.clear();
    for (uint64_t i = 0; i < count; ++i) {
      K key{};
      ar.Value(key, what);
      values.insert(key);
    }
  } else {
    for (K key : values) ar.Value(key, what);
  }
}

template <typename Archive, typename T, typename Item>
void SerializeOptional(Archive& ar, std::optional<T>& value, const char* what, Item item) {
  uint8_t present = value.has_value() ? 1 : 0;
  ar.Value(present, what);
  if constexpr (Archive::kLoading) {
    if (present > 1) ar.Fail(std::string("corrupt flag of ") + what);
    value.reset();
    if (present) value.emplace();
  }
  if (value) item(ar, *value);
}

}  // namespace piazza
