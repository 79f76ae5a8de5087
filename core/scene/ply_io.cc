#include "core/scene/ply_io.h"

#include <algorithm>
#include <array>
#include <bit>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "core/util/check.h"
#include "core/util/file.h"

namespace piazza {
namespace {

namespace fs = std::filesystem;

enum class Encoding { kAscii, kBinaryLittleEndian, kBinaryBigEndian };
enum class Type { kInt8, kUint8, kInt16, kUint16, kInt32, kUint32, kFloat32, kFloat64 };

struct TypeInfo {
  std::string_view name;
  std::string_view alias;
  size_t size;
};

// Indexed by Type.
constexpr TypeInfo kTypes[] = {
    {"char", "int8", 1}, {"uchar", "uint8", 1}, {"short", "int16", 2},   {"ushort", "uint16", 2},
    {"int", "int32", 4}, {"uint", "uint32", 4}, {"float", "float32", 4}, {"double", "float64", 8}};

// Vertex property names the writer uses itself, so they cannot name a scalar field.
constexpr std::string_view kReservedNames[] = {"x",  "y",   "z",     "nx",  "ny",
                                               "nz", "red", "green", "blue"};

size_t SizeOf(Type type) { return kTypes[static_cast<int>(type)].size; }
bool IsFloat(Type type) { return type == Type::kFloat32 || type == Type::kFloat64; }

std::optional<Type> ParseType(std::string_view name) {
  for (size_t i = 0; i < std::size(kTypes); ++i) {
    if (name == kTypes[i].name || name == kTypes[i].alias) return static_cast<Type>(i);
  }
  return std::nullopt;
}

struct Property {
  std::string name;
  Type type = Type::kFloat32;      // The item type for a list.
  std::optional<Type> count_type;  // Set for list properties only.
};

struct Element {
  std::string name;
  uint64_t count = 0;
  std::vector<Property> properties;
};

struct Header {
  Encoding encoding = Encoding::kAscii;
  std::vector<Element> elements;
  size_t body_offset = 0;  // First byte after the end_header line.
  size_t line_count = 0;   // Lines up to end_header, to number the lines of an ASCII body.
};

bool IsSpace(char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\v' || c == '\f'; }

// Splits `line` at runs of whitespace, and of commas too when `commas`.
std::vector<std::string_view> Tokenize(std::string_view line, bool commas = false) {
  std::vector<std::string_view> tokens;
  const auto is_separator = [commas](char c) {
    return IsSpace(c) || (commas && (c == ',' || c == ';'));
  };
  size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && is_separator(line[i])) ++i;
    const size_t start = i;
    while (i < line.size() && !is_separator(line[i])) ++i;
    if (i > start) tokens.push_back(line.substr(start, i - start));
  }
  return tokens;
}

// Returns the line at `*pos` without its "\n" or "\r\n" and moves `*pos` past it.
std::string_view NextLine(std::string_view text, size_t* pos) {
  const size_t end = std::min(text.find('\n', *pos), text.size());
  std::string_view line = text.substr(*pos, end - *pos);
  *pos = end < text.size() ? end + 1 : end;
  if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
  return line;
}

// Parses the whole token (an optional leading '+' is allowed) into an integer or floating type.
template <typename T>
bool ParseNumber(std::string_view token, T* value) {
  if (token.size() > 1 && token[0] == '+' && token[1] != '-') token.remove_prefix(1);
  const auto [end, error] = std::from_chars(token.data(), token.data() + token.size(), *value);
  return error == std::errc() && end == token.data() + token.size();
}

// Quotes a token for an error message, shortened and with unprintable bytes replaced.
std::string Quote(std::string_view text) {
  constexpr size_t kMaxLength = 40;
  std::string quoted = "'";
  for (const char c : text.substr(0, kMaxLength)) quoted += (c >= 0x20 && c < 0x7f) ? c : '?';
  return quoted + (text.size() > kMaxLength ? "...'" : "'");
}

// Floats are in [0, 1]; integers are clamped to 0..255.
uint8_t ToColor(double value, bool is_float) {
  if (is_float) value *= 255.0;
  if (!(value > 0.0)) return 0;  // Also NaN.
  if (value >= 255.0) return 255;
  return static_cast<uint8_t>(std::lround(value));
}

Header ParseHeader(const fs::path& path, std::string_view text) {
  size_t pos = 0;
  const std::vector<std::string_view> magic = Tokenize(NextLine(text, &pos));
  if (magic.size() != 1 || magic[0] != "ply") {
    throw IoError(path, "not a PLY file (missing 'ply' magic)");
  }
  Header header;
  bool has_format = false;
  for (size_t line_number = 2; pos < text.size(); ++line_number) {
    const std::vector<std::string_view> tokens = Tokenize(NextLine(text, &pos));
    const auto fail = [&](const std::string& what) {
      return IoError(path, "header line " + std::to_string(line_number) + ": " + what);
    };
    if (tokens.empty() || tokens[0] == "comment" || tokens[0] == "obj_info") continue;
    if (tokens[0] == "end_header") {
      if (!has_format) throw fail("no format line before end_header");
      header.body_offset = pos;
      header.line_count = line_number;
      return header;
    }
    if (tokens[0] == "format") {
      if (tokens.size() != 3) throw fail("expected 'format <encoding> 1.0'");
      if (tokens[1] == "ascii") {
        header.encoding = Encoding::kAscii;
      } else if (tokens[1] == "binary_little_endian") {
        header.encoding = Encoding::kBinaryLittleEndian;
      } else if (tokens[1] == "binary_big_endian") {
        header.encoding = Encoding::kBinaryBigEndian;
      } else {
        throw fail("unknown format " + Quote(tokens[1]));
      }
      has_format = true;
    } else if (tokens[0] == "element") {
      uint64_t count = 0;
      if (tokens.size() != 3 || !ParseNumber(tokens[2], &count)) {
        throw fail("expected 'element <name> <count>' with a non-negative count");
      }
      header.elements.push_back({std::string(tokens[1]), count, {}});
    } else if (tokens[0] == "property") {
      if (header.elements.empty()) throw fail("property before any element");
      const bool is_list = tokens.size() == 5 && tokens[1] == "list";
      if (tokens.size() != 3 && !is_list) {
        throw fail("expected 'property <type> <name>' or 'property list <type> <type> <name>'");
      }
      const auto parse_type = [&](std::string_view name) {
        const std::optional<Type> type = ParseType(name);
        if (!type) throw fail("unknown type " + Quote(name));
        return *type;
      };
      Property property{std::string(tokens.back()), parse_type(tokens[tokens.size() - 2]), {}};
      if (is_list) {
        property.count_type = parse_type(tokens[2]);
        if (IsFloat(*property.count_type)) throw fail("list count type must be an integer type");
      }
      for (const Property& other : header.elements.back().properties) {
        if (other.name == property.name) throw fail("duplicate property " + Quote(other.name));
      }
      header.elements.back().properties.push_back(std::move(property));
    } else {
      throw fail("unknown keyword " + Quote(tokens[0]) + " (missing end_header?)");
    }
  }
  throw IoError(path, "missing end_header");
}

// Where the cloud's attributes come from among the vertex properties (indices into a row).
struct VertexLayout {
  std::array<size_t, 3> position{};
  std::optional<std::array<size_t, 3>> normal;
  std::optional<std::array<size_t, 3>> color;
  std::array<bool, 3> color_is_float{};
  std::vector<size_t> fields;  // Property of cloud.fields[i].

  void Reserve(size_t count, PointCloud* cloud) const {
    cloud->points.reserve(count);
    if (normal) cloud->normals.reserve(count);
    if (color) cloud->colors.reserve(count);
    for (ScalarField& field : cloud->fields) field.values.reserve(count);
  }

  void Append(const std::vector<double>& row, PointCloud* cloud) const {
    cloud->points.emplace_back(row[position[0]], row[position[1]], row[position[2]]);
    if (normal) {
      cloud->normals.emplace_back(row[(*normal)[0]], row[(*normal)[1]], row[(*normal)[2]]);
    }
    if (color) {
      std::array<uint8_t, 3>& rgb = cloud->colors.emplace_back();
      for (int i = 0; i < 3; ++i) rgb[i] = ToColor(row[(*color)[i]], color_is_float[i]);
    }
    for (size_t i = 0; i < fields.size(); ++i) {
      cloud->fields[i].values.push_back(row[fields[i]]);
    }
  }
};

// Also adds the (empty) scalar fields to `cloud`.
VertexLayout MakeVertexLayout(const fs::path& path, const Element& vertex, PointCloud* cloud) {
  const std::vector<Property>& properties = vertex.properties;
  const auto find = [&](std::string_view name) -> std::optional<size_t> {
    for (size_t i = 0; i < properties.size(); ++i) {
      if (properties[i].name == name && !properties[i].count_type) return i;
    }
    return std::nullopt;
  };
  const auto find3 = [&](std::array<std::string_view, 3> names) {
    std::optional<std::array<size_t, 3>> indices;
    const std::optional<size_t> a = find(names[0]), b = find(names[1]), c = find(names[2]);
    if (a && b && c) indices = {*a, *b, *c};
    return indices;
  };
  VertexLayout layout;
  std::vector<bool> used(properties.size(), false);
  constexpr std::string_view kAxes[] = {"x", "y", "z"};
  for (int i = 0; i < 3; ++i) {
    const std::optional<size_t> index = find(kAxes[i]);
    if (!index)
      throw IoError(path, "vertex element is missing property '" + std::string(kAxes[i]) + "'");
    if (!IsFloat(properties[*index].type)) {
      throw IoError(path,
                    "vertex property '" + std::string(kAxes[i]) + "' must be float or double");
    }
    layout.position[i] = *index;
    used[*index] = true;
  }
  layout.normal = find3({"nx", "ny", "nz"});
  layout.color = find3({"red", "green", "blue"});
  if (!layout.color) layout.color = find3({"diffuse_red", "diffuse_green", "diffuse_blue"});
  for (int i = 0; i < 3; ++i) {
    if (layout.normal) used[(*layout.normal)[i]] = true;
    if (layout.color) {
      used[(*layout.color)[i]] = true;
      layout.color_is_float[i] = IsFloat(properties[(*layout.color)[i]].type);
    }
  }
  for (size_t i = 0; i < properties.size(); ++i) {
    if (used[i] || properties[i].count_type) continue;  // Lists are skipped.
    layout.fields.push_back(i);
    cloud->fields.push_back({properties[i].name, {}});
  }
  return layout;
}

// Reads the values of element instances from an ASCII (one instance per line) or binary body.
class BodyReader {
 public:
  BodyReader(const fs::path& path, std::string_view text, const Header& header)
      : path_(path),
        text_(text),
        pos_(header.body_offset),
        line_number_(header.line_count),
        ascii_(header.encoding == Encoding::kAscii),
        swap_((header.encoding == Encoding::kBinaryLittleEndian) !=
              (std::endian::native == std::endian::little)) {}

  // An upper bound on the instances of `element` the rest of the file can hold, to cap
  // allocations. Throws if a binary file cannot hold `element.count` instances.
  size_t MaxCount(const Element& element) const {
    uint64_t min_size = 0;  // An ASCII value takes at least one byte; lists may be empty.
    bool fixed_size = true;
    for (const Property& property : element.properties) {
      min_size += ascii_ ? 1 : SizeOf(property.count_type.value_or(property.type));
      fixed_size = fixed_size && !property.count_type;
    }
    const uint64_t fit = (text_.size() - pos_) / std::max<uint64_t>(min_size, 1);
    if (!ascii_ && element.count > fit) {
      const std::string count = std::to_string(element.count);
      throw IoError(
          path_,
          "truncated: " + (fixed_size
                               ? element.name + " " + std::to_string(fit) + " of " + count
                               : "file too short for " + count + " " + element.name + " elements"));
    }
    return static_cast<size_t>(std::min(element.count, fit));
  }

  void Begin(const Element& element, uint64_t index) {
    element_ = &element;
    index_ = index;
    if (!ascii_) return;
    do {
      if (pos_ >= text_.size()) Truncated();
      line_ = NextLine(text_, &pos_);
      ++line_number_;
    } while (std::all_of(line_.begin(), line_.end(), IsSpace));  // Blank lines are skipped.
  }

  void End() {
    if (ascii_ && !NextToken().empty()) throw Error("too many values for " + Where());
  }

  double Read(Type type) {
    if (ascii_) {
      const std::string_view token = NextToken();
      if (token.empty()) throw Error("too few values for " + Where());
      double value = 0.0;
      float float_value = 0.0f;  // Parsed as float so float values round-trip exactly.
      const bool ok =
          type == Type::kFloat32 ? ParseNumber(token, &float_value) : ParseNumber(token, &value);
      if (!ok) throw Error("invalid number " + Quote(token) + " in " + Where());
      return type == Type::kFloat32 ? float_value : value;
    }
    if (SizeOf(type) > text_.size() - pos_) Truncated();
    const char* data = text_.data() + pos_;
    pos_ += SizeOf(type);
    switch (type) {
      case Type::kInt8:
        return Load<int8_t>(data);
      case Type::kUint8:
        return Load<uint8_t>(data);
      case Type::kInt16:
        return Load<int16_t>(data);
      case Type::kUint16:
        return Load<uint16_t>(data);
      case Type::kInt32:
        return Load<int32_t>(data);
      case Type::kUint32:
        return Load<uint32_t>(data);
      case Type::kFloat32:
        return Load<float>(data);
      case Type::kFloat64:
        return Load<double>(data);
    }
    return 0.0;
  }

  void SkipList(const Property& property) {
    const double count = Read(*property.count_type);
    if (!(count >= 0.0 && count <= 1e15) || count != std::floor(count)) {
      throw Error("invalid list count in " + Where());
    }
    const auto n = static_cast<uint64_t>(count);
    if (ascii_) {
      for (uint64_t i = 0; i < n; ++i) Read(property.type);  // Stops at the end of the line.
    } else {
      if (n > (text_.size() - pos_) / SizeOf(property.type)) Truncated();
      pos_ += n * SizeOf(property.type);
    }
  }

 private:
  template <typename T>
  T Load(const char* data) const {
    std::array<char, sizeof(T)> bytes;
    std::memcpy(bytes.data(), data, sizeof(T));
    if (swap_) std::reverse(bytes.begin(), bytes.end());
    return std::bit_cast<T>(bytes);
  }

  std::string_view NextToken() {
    while (!line_.empty() && IsSpace(line_.front())) line_.remove_prefix(1);
    size_t length = 0;
    while (length < line_.size() && !IsSpace(line_[length])) ++length;
    const std::string_view token = line_.substr(0, length);
    line_.remove_prefix(length);
    return token;
  }

  std::string Where() const {
    return element_->name + " " + std::to_string(index_) + " of " + std::to_string(element_->count);
  }
  IoError Error(const std::string& what) const {
    return IoError(path_, ascii_ ? "line " + std::to_string(line_number_) + ": " + what : what);
  }
  [[noreturn]] void Truncated() const { throw IoError(path_, "truncated: " + Where()); }

  const fs::path& path_;
  std::string_view text_;
  size_t pos_;
  size_t line_number_;
  bool ascii_;
  bool swap_;
  const Element* element_ = nullptr;
  uint64_t index_ = 0;
  std::string_view line_;  // The unread rest of the current ASCII line.
};

template <typename T>
void AppendText(std::string* out, T value) {
  std::array<char, 32> buffer;  // Shortest form that parses back to the same value.
  const std::to_chars_result result = std::to_chars(buffer.data(), buffer.data() + 32, value);
  out->append(buffer.data(), result.ptr);
}

template <typename T>
void AppendLittleEndian(std::string* out, T value) {
  auto bytes = std::bit_cast<std::array<char, sizeof(T)>>(value);
  if constexpr (std::endian::native == std::endian::big) std::reverse(bytes.begin(), bytes.end());
  out->append(bytes.data(), bytes.size());
}

bool EqualsIgnoreCase(std::string_view a, std::string_view b) {
  return std::equal(a.begin(), a.end(), b.begin(), b.end(), [](char x, char y) {
    return std::tolower(static_cast<unsigned char>(x)) ==
           std::tolower(static_cast<unsigned char>(y));
  });
}

// A header line of a text cloud: its first field names the x coordinate ("x", "X", "//X",
// quoted or not), so a mistyped number on the first data line is still reported as one.
bool IsHeaderLine(std::string_view line) {
  while (!line.empty() && (line.front() == '"' || line.front() == '\'' || IsSpace(line.front()))) {
    line.remove_prefix(1);
  }
  return !line.empty() && (line.front() == 'x' || line.front() == 'X');
}

// Splits a header at commas or semicolons when it has any (names may hold spaces there, as
// CloudCompare's "M3C2 distance"), else at whitespace; quotes around names are removed.
std::vector<std::string> SplitHeader(std::string_view line) {
  const bool delimited = line.find_first_of(",;") != std::string_view::npos;
  std::vector<std::string> names;
  size_t start = 0;
  while (start <= line.size()) {
    size_t end = delimited ? line.find_first_of(",;", start) : start;
    if (!delimited) {
      while (start < line.size() && IsSpace(line[start])) ++start;
      end = start;
      while (end < line.size() && !IsSpace(line[end])) ++end;
      if (end == start) break;
    }
    end = std::min(end, line.size());
    std::string_view name = line.substr(start, end - start);
    while (!name.empty() && IsSpace(name.front())) name.remove_prefix(1);
    while (!name.empty() && IsSpace(name.back())) name.remove_suffix(1);
    if (name.size() >= 2 && (name.front() == '"' || name.front() == '\'') &&
        name.back() == name.front()) {
      name = name.substr(1, name.size() - 2);
    }
    names.emplace_back(name);
    start = end + 1;
  }
  return names;
}

}  // namespace

PointCloud ReadPly(const fs::path& path) {
  const std::string text = ReadFileToString(path);
  const Header header = ParseHeader(path, text);
  const Element* vertex = nullptr;
  for (const Element& element : header.elements) {
    if (element.name != "vertex") continue;
    if (vertex != nullptr) throw IoError(path, "more than one vertex element");
    vertex = &element;
  }
  if (vertex == nullptr) throw IoError(path, "header has no vertex element");
  PointCloud cloud;
  const VertexLayout layout = MakeVertexLayout(path, *vertex, &cloud);
  BodyReader reader(path, text, header);
  std::vector<double> row;
  for (const Element& element : header.elements) {  // Elements come in header order.
    if (element.properties.empty()) continue;       // Nothing stored per instance.
    const size_t max_count = reader.MaxCount(element);
    if (&element == vertex) layout.Reserve(max_count, &cloud);
    row.assign(element.properties.size(), 0.0);
    for (uint64_t i = 0; i < element.count; ++i) {
      reader.Begin(element, i);
      for (size_t p = 0; p < element.properties.size(); ++p) {
        const Property& property = element.properties[p];
        if (property.count_type) {
          reader.SkipList(property);
        } else {
          row[p] = reader.Read(property.type);
        }
      }
      reader.End();
      if (&element == vertex) layout.Append(row, &cloud);
    }
  }
  return cloud;
}

void WritePly(const fs::path& path, const PointCloud& cloud, PlyFormat format,
              bool float_coordinates, const std::vector<std::string>* field_names) {
  cloud.CheckConsistent();
  PZ_CHECK(field_names == nullptr || field_names->size() == cloud.fields.size())
      << "one PLY name per field";
  const auto name_of = [&](size_t f) -> const std::string& {
    return field_names != nullptr ? (*field_names)[f] : cloud.fields[f].name;
  };
  for (size_t i = 0; i < cloud.fields.size(); ++i) {
    const std::string& name = name_of(i);
    PZ_CHECK(!name.empty() &&
             std::none_of(name.begin(), name.end(),
                          [](char c) { return std::isspace(static_cast<unsigned char>(c)); }))
        << "PLY field name must be non-empty without whitespace: '" << name << "'";
    PZ_CHECK(std::find(std::begin(kReservedNames), std::end(kReservedNames), name) ==
             std::end(kReservedNames))
        << "field name '" << name << "' is reserved for a PLY vertex property";
    for (size_t j = 0; j < i; ++j) {
      PZ_CHECK_NE(name_of(j), name) << "duplicate field name";
    }
  }
  const bool ascii = format == PlyFormat::kAscii;
  std::string out = "ply\nformat ";
  out += ascii ? "ascii" : "binary_little_endian";
  out += " 1.0\ncomment written by Piazza\nelement vertex " + std::to_string(cloud.size()) + "\n";
  for (const char* axis : {"x", "y", "z"}) {
    out += std::string("property ") + (float_coordinates ? "float " : "double ") + axis + "\n";
  }
  if (cloud.HasNormals()) out += "property float nx\nproperty float ny\nproperty float nz\n";
  if (cloud.HasColors()) out += "property uchar red\nproperty uchar green\nproperty uchar blue\n";
  // A field is stored as float when every value survives the round trip (NaN included),
  // else as double (GPS times, large counts).
  std::vector<bool> wide(cloud.fields.size(), false);
  for (size_t f = 0; f < cloud.fields.size(); ++f) {
    wide[f] = std::any_of(
        cloud.fields[f].values.begin(), cloud.fields[f].values.end(),
        [](double v) { return static_cast<double>(static_cast<float>(v)) != v && !std::isnan(v); });
    out += std::string("property ") + (wide[f] ? "double " : "float ") + name_of(f) + "\n";
  }
  out += "end_header\n";

  const size_t row_size = (float_coordinates ? 12 : 24) + (cloud.HasNormals() ? 12 : 0) +
                          (cloud.HasColors() ? 3 : 0) + 8 * cloud.fields.size();
  out.reserve(out.size() + cloud.size() * (ascii ? 2 * row_size + 8 : row_size));
  for (size_t i = 0; i < cloud.size(); ++i) {
    bool first = true;
    const auto emit = [&](auto value) {
      if (!ascii) return AppendLittleEndian(&out, value);
      if (!first) out += ' ';
      first = false;
      AppendText(&out, value);
    };
    for (int k = 0; k < 3; ++k) {
      if (float_coordinates) {
        emit(static_cast<float>(cloud.points[i][k]));
      } else {
        emit(cloud.points[i][k]);
      }
    }
    if (cloud.HasNormals()) {
      for (int k = 0; k < 3; ++k) emit(cloud.normals[i][k]);
    }
    if (cloud.HasColors()) {
      for (int k = 0; k < 3; ++k) emit(cloud.colors[i][k]);
    }
    for (size_t f = 0; f < cloud.fields.size(); ++f) {
      if (wide[f]) {
        emit(cloud.fields[f].values[i]);
      } else {
        emit(static_cast<float>(cloud.fields[f].values[i]));
      }
    }
    if (ascii) out += '\n';
  }
  WriteFileAtomic(path, out);
}

PointCloud ReadXyz(const fs::path& path) {
  const std::string text = ReadFileToString(path);
  PointCloud cloud;
  std::vector<std::string> names;  // From a "//X Y Z R G B ..." header line.
  std::vector<double> values;
  size_t columns = 0;  // Of the first data line; 0 before it.
  bool has_colors = false;
  size_t pos = 0;
  for (size_t line_number = 1; pos < text.size(); ++line_number) {
    std::string_view line = NextLine(text, &pos);
    while (!line.empty() && IsSpace(line.front())) line.remove_prefix(1);
    if (line.empty() || line.front() == '#') continue;
    if (line.starts_with("//")) {  // The first one before any data names the columns.
      if (columns == 0 && names.empty()) {
        for (const std::string_view name : Tokenize(line.substr(2), true)) names.emplace_back(name);
      }
      continue;
    }
    const std::string where = "line " + std::to_string(line_number) + ": ";
    const std::vector<std::string_view> tokens = Tokenize(line, true);
    values.resize(tokens.size());
    bool numeric = true;
    for (size_t i = 0; i < tokens.size() && numeric; ++i) {
      numeric = ParseNumber(tokens[i], &values[i]);
    }
    if (!numeric && columns == 0 && names.empty() && IsHeaderLine(line)) {
      names = SplitHeader(line);  // "X,Y,Z,..." or "x y z ..." as PDAL and CloudCompare write.
      continue;
    }
    for (size_t i = 0; i < tokens.size(); ++i) {
      if (!ParseNumber(tokens[i], &values[i])) {
        throw IoError(path, where + "invalid number " + Quote(tokens[i]));
      }
    }
    if (columns == 0) {
      if (tokens.size() < 3) {
        throw IoError(path, where + "expected at least 3 columns (x y z), got " +
                                std::to_string(tokens.size()));
      }
      columns = tokens.size();
      // Columns 3-5 are colours if there are at least 6 columns and either the header names
      // them R G B (or Red Green Blue, any case) or, when the header does not name them, the
      // first data line has integers in 0..255 there. Later colour values are clamped.
      if (columns >= 6 && names.size() >= 6) {
        has_colors = (EqualsIgnoreCase(names[3], "r") || EqualsIgnoreCase(names[3], "red")) &&
                     (EqualsIgnoreCase(names[4], "g") || EqualsIgnoreCase(names[4], "green")) &&
                     (EqualsIgnoreCase(names[5], "b") || EqualsIgnoreCase(names[5], "blue"));
      } else if (columns >= 6) {
        has_colors = std::all_of(values.begin() + 3, values.begin() + 6, [](double v) {
          return v >= 0.0 && v <= 255.0 && v == std::floor(v);
        });
      }
      for (size_t c = has_colors ? 6 : 3; c < columns; ++c) {
        std::string name = c < names.size() ? names[c] : "field" + std::to_string(c);
        if (cloud.FindField(name) != nullptr) name = "field" + std::to_string(c);
        cloud.fields.push_back({name, {}});
      }
    } else if (tokens.size() != columns) {
      throw IoError(path, where + "expected " + std::to_string(columns) +
                              " columns like the first data line, got " +
                              std::to_string(tokens.size()));
    }
    cloud.points.emplace_back(values[0], values[1], values[2]);
    if (has_colors) {
      cloud.colors.push_back(
          {ToColor(values[3], false), ToColor(values[4], false), ToColor(values[5], false)});
    }
    const size_t first_field = has_colors ? 6 : 3;
    for (size_t f = 0; f < cloud.fields.size(); ++f) {
      cloud.fields[f].values.push_back(values[first_field + f]);
    }
  }
  return cloud;
}

}  // namespace piazza
