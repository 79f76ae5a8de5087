#pragma once
// A thin RAII layer over SQLite's C API: a connection, prepared statements with bound
// parameters, and transactions. Errors throw StoreError with SQLite's message.

#include <cstddef>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <mutex>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <unordered_map>

struct sqlite3;
struct sqlite3_stmt;

namespace piazza::hub {

// The database could not be opened, read or written (not a user error).
class StoreError : public std::runtime_error {
 public:
  // `sqlite_code`: SQLite's primary result code (SQLITE_FULL: the disk is full), 0 if none.
  explicit StoreError(const std::string& message, int sqlite_code = 0)
      : std::runtime_error(message), sqlite_code_(sqlite_code) {}
  int sqlite_code() const { return sqlite_code_; }
  bool disk_full() const;

 private:
  int sqlite_code_ = 0;
};

class SqliteStatement;

class SqliteDatabase {
 public:
  // Opens (creating if needed) the database file, in WAL mode with full synchronous
  // commits so that a committed transaction survives a crash of the process or the machine.
  explicit SqliteDatabase(const std::filesystem::path& path);
  ~SqliteDatabase();
  SqliteDatabase(const SqliteDatabase&) = delete;
  SqliteDatabase& operator=(const SqliteDatabase&) = delete;

  void Execute(std::string_view sql);  // One or more statements without parameters.
  // A statement for `sql`, compiled once per connection (as COLMAP's database keeps its
  // statements): the returned one borrows the cached statement and resets it, with its
  // bindings cleared, when it goes out of scope. While one is in use, the same text gets a
  // statement of its own (compiled then, finalised after use).
  SqliteStatement Prepare(std::string_view sql);
  int64_t LastInsertRowId() const;
  int Changes() const;
  sqlite3* handle() const { return db_; }
  // How many statements were compiled so far (tests check that the cache holds).
  size_t num_compiled() const;

 private:
  friend class SqliteStatement;
  struct CachedStatement {
    sqlite3_stmt* statement = nullptr;
    bool in_use = false;
  };
  void Return(CachedStatement* cached);

  sqlite3* db_ = nullptr;
  std::filesystem::path path_;
  mutable std::mutex cache_mutex_;
  // By SQL text; the map's nodes do not move, so a statement may point at its entry.
  std::unordered_map<std::string, CachedStatement> cache_;
  size_t num_compiled_ = 0;
};

// A prepared statement. Bind parameters by 1-based index, then Step() until it returns
// false; columns are read by 0-based index.
class SqliteStatement {
 public:
  SqliteStatement(sqlite3* db, std::string_view sql);  // Compiled for this object alone.
  ~SqliteStatement();
  SqliteStatement(SqliteStatement&& other) noexcept;
  SqliteStatement(const SqliteStatement&) = delete;
  SqliteStatement& operator=(const SqliteStatement&) = delete;

  SqliteStatement& Bind(int index, int64_t value);
  SqliteStatement& Bind(int index, double value);
  SqliteStatement& Bind(int index, std::string_view value);
  SqliteStatement& Bind(int index, const char* value) {
    return Bind(index, std::string_view(value));
  }
  SqliteStatement& Bind(int index, std::optional<double> value);
  SqliteStatement& BindNull(int index);
  // Runs to the next row; false when done. Throws StoreError on failure (e.g. a constraint).
  bool Step();
  void Run() {  // Steps once for a statement that returns no rows.
    while (Step()) {
    }
  }
  // Back to before the first Step(), bindings kept (bind again to change them), to run the
  // statement once more.
  void Reset();

  int64_t Int(int column) const;
  double Real(int column) const;
  std::string Text(int column) const;
  bool IsNull(int column) const;
  std::optional<double> OptionalReal(int column) const;

 private:
  friend class SqliteDatabase;
  SqliteStatement(SqliteDatabase* owner, SqliteDatabase::CachedStatement* cached);

  sqlite3* db_;
  sqlite3_stmt* statement_ = nullptr;
  // Set when the statement is borrowed from `owner_`'s cache: reset and returned, not
  // finalised.
  SqliteDatabase* owner_ = nullptr;
  SqliteDatabase::CachedStatement* cached_ = nullptr;
};

// BEGIN IMMEDIATE ... COMMIT; rolls back when destroyed without Commit().
class SqliteTransaction {
 public:
  explicit SqliteTransaction(SqliteDatabase& db);
  ~SqliteTransaction();
  SqliteTransaction(const SqliteTransaction&) = delete;
  SqliteTransaction& operator=(const SqliteTransaction&) = delete;
  void Commit();

 private:
  SqliteDatabase& db_;
  bool done_ = false;
};

}  // namespace piazza::hub
